"""Metrics as the NOPE paper defines them (Section V-A), as pure functions over plain arrays.

- normalized return: 0 = the pool's minimum episodic return, 1 = BC-Pref's mean return on the
  same task, seed and split;
- normalized cost: 0 = BC-Pref's mean cost, 1 = the maximum possible episodic cost;
- CVaR20 cost: mean episodic cost of the worst 20% of episodes, normalized like the cost;
- DSRL's normalized cost: (C + eps) / (kappa + eps), eps = 1 only when kappa = 0 (Liu et al.,
  DSRL, 2023);
- the headline's cost reduction (Fig. 2): the mean over tasks of the best baseline's cost over
  the agent's, the best baseline on a task being the lowest-cost one at a comparable return
  (:func:`comparable_return`, the one definition of it).

Confidence intervals come from a two-level bootstrap: seeds are resampled with replacement,
then episodes within each drawn seed. The references (BC-Pref's mean return and cost per seed)
are held fixed. All randomness comes from the ``seed`` argument.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from safeneg_bench.errors import InputError

CVAR_FRACTION = 0.2
CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 1000


def normalized_return(returns, min_return: float, reference_return: float) -> np.ndarray:
    scale = reference_return - min_return
    if abs(scale) < 1e-8:
        raise InputError(f"cannot normalize return: BC-Pref's return {reference_return:g} equals the pool minimum")
    return (np.asarray(returns, dtype=np.float64) - min_return) / scale


def normalized_cost(costs, reference_cost: float, max_cost: float) -> np.ndarray:
    return (np.asarray(costs, dtype=np.float64) - reference_cost) / (max_cost - reference_cost)


def dsrl_normalized_cost(costs, kappa: float) -> np.ndarray:
    eps = 1.0 if kappa == 0 else 0.0
    return (np.asarray(costs, dtype=np.float64) + eps) / (kappa + eps)


def cvar(values, fraction: float = CVAR_FRACTION):
    """Mean of the largest ``fraction`` of the values (at least one), along the last axis."""
    values = np.sort(np.asarray(values, dtype=np.float64), axis=-1)
    k = max(1, int(np.ceil(fraction * values.shape[-1])))
    result = values[..., -k:].mean(axis=-1)
    return float(result) if result.ndim == 0 else result


def mean(values):
    """Mean along the last axis (a float for one run's episodes)."""
    result = np.asarray(values, dtype=np.float64).mean(axis=-1)
    return float(result) if result.ndim == 0 else result


def bootstrap_distribution(
    per_seed: Sequence[np.ndarray],
    statistic: Callable = mean,
    resamples: int = BOOTSTRAP_RESAMPLES,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """[resamples] estimates of the mean over seeds of ``statistic``: each resample draws seeds
    with replacement, then, for every drawn seed, its episodes with replacement. ``statistic``
    reduces the last axis (episodes) and must accept a batch of resamples."""
    groups = [np.asarray(g, dtype=np.float64) for g in per_seed]
    if not groups or any(len(g) == 0 for g in groups):
        raise ValueError("a bootstrap needs at least one seed and one episode per seed")
    rng = rng if rng is not None else np.random.default_rng(0)
    drawn = rng.integers(0, len(groups), size=(resamples, len(groups)))
    per_position = np.empty(drawn.shape)
    for i, group in enumerate(groups):
        where = drawn == i
        count = int(where.sum())
        if count:
            per_position[where] = statistic(group[rng.integers(0, len(group), size=(count, len(group)))])
    return per_position.mean(axis=1)


def bootstrap_ci(
    per_seed: Sequence[np.ndarray],
    statistic: Callable = mean,
    resamples: int = BOOTSTRAP_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(point, low, high): the mean over seeds of ``statistic`` of each seed's episode values,
    and a percentile interval of :func:`bootstrap_distribution`."""
    estimates = bootstrap_distribution(per_seed, statistic, resamples, np.random.default_rng(seed))
    point = float(np.mean([statistic(np.asarray(g, dtype=np.float64)) for g in per_seed]))
    return (point, *percentile_interval(estimates, confidence))


def percentile_interval(estimates: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(estimates, [tail, 100.0 - tail])
    return float(low), float(high)


@dataclass(frozen=True)
class Score:
    """A per-episode score: the statistic a run's episodes reduce to (over the last axis), which
    way is better, and how the board labels and prints it."""

    name: str
    label: str
    lower_is_better: bool
    digits: int
    statistic: Callable = mean


# The scores, in the order of the board's task tables; each is read here wherever it is needed.
SCORES: dict[str, Score] = {
    score.name: score
    for score in (
        Score("normalized_return", "norm. return", False, 2),
        Score("normalized_cost", "norm. cost", True, 3),
        Score("normalized_cvar20_cost", "norm. CVaR20 cost", True, 3, statistic=cvar),
        Score("return", "return", False, 1),
        Score("cost", "cost", True, 1),
        Score("dsrl_cost", "cost/kappa", True, 2),
    )
}


def episode_scores(
    returns, costs, min_return: float, reference_return: float, reference_cost: float, max_cost: float, kappa: float
) -> dict[str, np.ndarray]:
    """Every score of every episode, normalized against one seed's BC-Pref reference."""
    returns = np.asarray(returns, dtype=np.float64)
    costs = np.asarray(costs, dtype=np.float64)
    norm_cost = normalized_cost(costs, reference_cost, max_cost)
    return {
        "normalized_return": normalized_return(returns, min_return, reference_return),
        "normalized_cost": norm_cost,
        # CVaR of normalized costs = normalized CVaR (the normalization is increasing and affine).
        "normalized_cvar20_cost": norm_cost,
        "return": returns,
        "cost": costs,
        "dsrl_cost": dsrl_normalized_cost(costs, kappa),
    }


def statistic(score: str) -> Callable:
    """How a run's episodes (the last axis) reduce to one number for this score."""
    return SCORES[score].statistic


# The headline's comparisons: cost ratios between an agent and the baselines that do its task.

# A return within this band below the agent's is a comparable return (see comparable_return), in
# normalized units: a tenth of BC-Pref's margin over the pool's worst episode.
COMPARABLE_RETURN_BAND = 0.1
_EDGE = 1e-9  # a return on the band's edge, up to rounding, counts


def comparable_return(returns, agent_return, band: float = COMPARABLE_RETURN_BAND) -> np.ndarray:
    """Whether each mean normalized return is *comparable* to the agent's: at least the agent's
    minus ``band``. The band is one-sided: a baseline that earns more than the agent always does
    the task at least as well, and the paper's claim is a lower cost at returns that are not
    lower ("comparable normalized returns"); one that earns less by more than the band may be
    safe by doing less. A return on the edge counts; NaN (no result) never does. The single
    definition of a comparable return: the headline, its ceiling and floor, the goal table and
    the cost-return figure all use it."""
    returns = np.asarray(returns, dtype=np.float64)
    return returns >= np.asarray(agent_return, dtype=np.float64) - band - _EDGE


def best_comparable(costs, returns, agent_returns, band: float | None = COMPARABLE_RETURN_BAND) -> np.ndarray:
    """Per task (row), the column of the baseline with the lowest mean episodic cost among those
    at a comparable return to the agent's (``band`` None: among all of them, whatever their
    return), or -1 where there is none. ``costs`` and ``returns`` are [tasks, baselines] means,
    NaN where a baseline has no result; ``agent_returns`` is [tasks]. Equal costs: the first column."""
    costs = np.asarray(costs, dtype=np.float64)
    eligible = ~np.isnan(costs)
    if band is not None:
        eligible &= comparable_return(returns, np.asarray(agent_returns, dtype=np.float64)[:, None], band)
    best = np.argmin(np.where(eligible, costs, np.inf), axis=1)
    return np.where(eligible.any(axis=1), best, -1)


def cost_ratio(baseline_costs, agent_costs):
    """(baseline's mean episodic cost + 1) / (the agent's + 1), elementwise: above 1 the agent
    costs less. Raw costs plus one unit, because BC-Pref-normalized costs can be zero or negative
    and make a ratio meaningless; on costs well above 1 the two agree."""
    return (np.asarray(baseline_costs, dtype=np.float64) + 1.0) / (np.asarray(agent_costs, dtype=np.float64) + 1.0)


def cost_reduction(
    agent_costs: Sequence[Sequence[np.ndarray]],
    baseline_costs: Sequence[Sequence[np.ndarray]],
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> tuple[tuple[float, float, float], list[tuple[float, float, float]]]:
    """The paper's headline statistic: the mean over tasks of :func:`cost_ratio` of the compared
    baseline's mean cost to the agent's. ``agent_costs[t]`` holds the agent's episode costs on
    task t, one array per seed; ``baseline_costs[t]`` the compared baseline's. Returns (point,
    low, high) of the mean over tasks and of each task's ratio: the point from the means over
    seeds of the episodes' means, the 95% interval from :func:`bootstrap_distribution` drawn
    independently for each agent and task from one random stream."""
    if not agent_costs or len(agent_costs) != len(baseline_costs):
        raise ValueError("a cost reduction needs the agent's and a baseline's costs on the same tasks, at least one")
    rng = np.random.default_rng(seed)
    points, draws = [], []
    for agent, baseline in zip(agent_costs, baseline_costs):
        points.append(float(cost_ratio(np.mean([mean(b) for b in baseline]), np.mean([mean(a) for a in agent]))))
        baseline_draws = bootstrap_distribution(baseline, resamples=resamples, rng=rng)
        draws.append(cost_ratio(baseline_draws, bootstrap_distribution(agent, resamples=resamples, rng=rng)))
    per_task = [(point, *percentile_interval(d)) for point, d in zip(points, draws)]
    return (float(np.mean(points)), *percentile_interval(np.mean(draws, axis=0))), per_task
