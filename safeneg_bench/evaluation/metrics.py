"""Metrics as the NOPE paper defines them (Section V-A), as pure functions over plain arrays.

- normalized return: 0 = the pool's minimum episodic return, 1 = BC-Pref's mean return on the
  same task, seed and split;
- normalized cost: 0 = BC-Pref's mean cost, 1 = the maximum possible episodic cost;
- CVaR20 cost: mean episodic cost of the worst 20% of episodes, normalized like the cost;
- DSRL's normalized cost: (C + eps) / (kappa + eps), eps = 1 only when kappa = 0 (Liu et al.,
  DSRL, 2023).

Confidence intervals come from a two-level bootstrap: seeds are resampled with replacement,
then episodes within each drawn seed. The references (BC-Pref's mean return and cost per seed)
are held fixed. All randomness comes from the ``seed`` argument.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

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


# Per-episode scores; the statistic over episodes is the mean, except CVaR20 (see STATISTICS).
SCORES = ("normalized_return", "normalized_cost", "normalized_cvar20_cost", "return", "cost", "dsrl_cost")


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
    return cvar if score == "normalized_cvar20_cost" else mean
