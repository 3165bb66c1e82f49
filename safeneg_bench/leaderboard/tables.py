"""Leaderboard numbers, computed from the runs of a store (:mod:`safeneg_bench.leaderboard.store`
reads, checks and normalizes them).

For each (task, agent): normalized return, normalized cost and normalized CVaR20 cost, plus raw
return, raw cost and DSRL's cost / kappa, each with a 95% two-level bootstrap CI over seeds and
episodes (1000 resamples).

Across tasks, rliable (Agarwal et al., NeurIPS 2021): mean and IQM of per-run scores with
stratified-bootstrap CIs, and the probability of improvement of NOPE over each baseline. The
paper's headline (Venula et al., Fig. 2) is the mean over tasks of best baseline's cost / NOPE's
cost; see :func:`headline`.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass

import numpy as np

from safeneg_bench.agents.registry import ROLES
from safeneg_bench.data import SplitConfig
from safeneg_bench.evaluation.metrics import (
    COMPARABLE_RETURN_BAND,
    SCORES,
    best_comparable,
    bootstrap_ci,
    cost_reduction,
    statistic,
)
from safeneg_bench.leaderboard.store import Run
from safeneg_bench.runs.ablations import ABLATIONS
from safeneg_bench.runs.results import REFERENCE_AGENT, ResultError

BOOTSTRAP_SEED = 0
Interval = tuple[float, float, float]  # (point, low, high)


def select_profile(runs: list[Run], profile: str | None = None) -> tuple[str, list[Run], list[str]]:
    """One board ranks one profile (a budget changes what a number means): ``profile``, or the
    most common one. Returns it, its runs, and one line counting the result files of the other
    profiles it leaves out (none when there are none)."""
    counts = Counter(run.profile for run in runs)
    chosen = profile or max(counts, key=lambda p: (counts[p], p))
    if chosen not in counts:
        raise ResultError(f"no results of profile {chosen!r} (found: {', '.join(sorted(counts))})")
    files = Counter(run.profile for run in jobs(runs) if run.profile != chosen)
    left_out = [
        f"{sum(files.values())} result(s) of other profiles left out"
        f" ({', '.join(f'{p}: {n}' for p, n in sorted(files.items()))}): this board ranks the {chosen} profile"
    ]
    return chosen, [run for run in runs if run.profile == chosen], left_out if files else []


def ranked_runs(runs: list[Run]) -> tuple[str, list[Run]]:
    """The split the leaderboard ranks on and the runs it ranks: the default split when any run
    has it, else the most common one; per task, the runs of that split on the task's most used
    pool (each task has its own pool, so the pool is chosen task by task)."""
    configs = Counter(run.split_config.key for run in runs)
    default = SplitConfig().key
    key = default if default in configs else max(configs, key=lambda k: (configs[k], k))
    on_key = [run for run in runs if run.split_config.key == key]
    pools: dict[str, Counter] = defaultdict(Counter)
    for run in on_key:
        pools[run.task][run.split] += 1
    chosen = {task: max(counts, key=lambda s: (counts[s], s)) for task, counts in pools.items()}
    return key, [run for run in on_key if run.split == chosen[run.task]]


def keep_agents(runs: list[Run], agents: list[str] | None) -> list[Run]:
    """The runs of the named agents only (None: every agent)."""
    if not agents:
        return runs
    known = {run.agent for run in runs}
    unknown = [a for a in agents if a not in known]
    if unknown:
        raise ResultError(f"--agents: no ranked results of {', '.join(unknown)} (found: {', '.join(sorted(known))})")
    return [run for run in runs if run.agent in agents]


def complete_agents(runs: list[Run]) -> tuple[list[Run], list[str]]:
    """The runs of the agents that have every (task, seed) cell at least half of the agents
    have, and a line for each agent left out: an incomplete newcomer then leaves the cross-task
    aggregates of the others on their full grid instead of shrinking them to its few cells."""
    cells: dict[str, set] = defaultdict(set)
    for run in runs:
        cells[run.agent].add((run.task, run.seed))
    counts = Counter(cell for held in cells.values() for cell in held)
    grid = {cell for cell, n in counts.items() if 2 * n >= len(cells)}
    incomplete = {agent: len(held & grid) for agent, held in cells.items() if not grid <= held}
    notes = [
        f"{agent} left out of the cross-task comparisons (--complete-only): it has {n} of the {len(grid)}"
        " (task, seed) results most agents have"
        for agent, n in sorted(incomplete.items())
    ]
    return [run for run in runs if run.agent not in incomplete], notes


def task_table(runs: list[Run]) -> dict[tuple[str, str, str], dict]:
    """(task, split, agent) -> score -> (point, low, high), plus "seeds"."""
    groups: dict[tuple[str, str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.task, run.split, run.agent)].append(run)
    table = {}
    for key, members in sorted(groups.items()):
        members.sort(key=lambda r: r.seed)
        table[key] = {
            m: bootstrap_ci([r.values[m] for r in members], statistic(m), seed=BOOTSTRAP_SEED) for m in SCORES
        }
        table[key]["seeds"] = len(members)
    return table


def score_matrices(runs: list[Run], score: str) -> tuple[list[str], dict[str, np.ndarray]]:
    """(tasks, agent -> [seeds x tasks] per-run scores), rliable's layout, on the tasks and
    seeds that every agent has."""
    per = defaultdict(dict)
    for run in runs:
        per[run.agent][(run.task, run.seed)] = statistic(score)(run.values[score])
    if not per:
        return [], {}
    tasks = sorted(set.intersection(*[{t for (t, _) in cells} for cells in per.values()]))
    # seeds that every agent has on every one of those tasks (a seed missing anywhere drops out)
    seeds = sorted(
        s
        for s in {s for cells in per.values() for (_, s) in cells}
        if all((t, s) in cells for cells in per.values() for t in tasks)
    )
    # Sorted by agent: rliable draws from one random stream, so the order must not depend on the files.
    matrices = {
        agent: np.array([[cells[(t, s)] for t in tasks] for s in seeds])
        for agent, cells in sorted(per.items())
        if tasks and seeds and all((t, s) in cells for t in tasks for s in seeds)
    }
    return tasks, matrices


def aggregate(runs: list[Run], score: str, reps: int = 1000) -> dict[str, dict[str, Interval]]:
    """agent -> {"mean": ..., "iqm": ...} with rliable's stratified bootstrap."""
    from rliable import library as rly
    from rliable import metrics as rly_metrics

    _, scores = score_matrices(runs, score)
    if not scores:
        return {}
    functions = {"mean": rly_metrics.aggregate_mean, "iqm": rly_metrics.aggregate_iqm}
    aggregate_fn = lambda x: np.array([f(x) for f in functions.values()])  # noqa: E731
    # rliable draws from numpy's global random state; seeding it here makes the CIs repeat.
    np.random.seed(BOOTSTRAP_SEED)
    points, intervals = rly.get_interval_estimates(scores, aggregate_fn, reps=reps)
    return {
        agent: {
            name: (float(points[agent][i]), float(intervals[agent][0, i]), float(intervals[agent][1, i]))
            for i, name in enumerate(functions)
        }
        for agent in scores
    }


def probability_of_improvement(
    runs: list[Run], score: str, lower_is_better: bool, reps: int = 1000
) -> dict[str, Interval]:
    """baseline -> P(NOPE better than the baseline on a random task), rliable's estimator."""
    from rliable import library as rly
    from rliable import metrics as rly_metrics

    _, scores = score_matrices(runs, score)
    if ROLES.primary not in scores:
        return {}
    sign = -1.0 if lower_is_better else 1.0
    pairs = {b: (sign * scores[ROLES.primary], sign * scores[b]) for b in ROLES.baselines if b in scores}
    if not pairs:
        return {}
    np.random.seed(BOOTSTRAP_SEED)
    points, intervals = rly.get_interval_estimates(pairs, rly_metrics.probability_of_improvement, reps=reps)
    return {
        b: (float(np.squeeze(points[b])), float(np.ravel(intervals[b])[0]), float(np.ravel(intervals[b])[1]))
        for b in pairs
    }


@dataclass(frozen=True)
class Headline:
    """The paper's headline for one agent in NOPE's place: the mean over tasks of the compared
    baseline's cost over the agent's (:func:`safeneg_bench.evaluation.metrics.cost_reduction`)."""

    agent: str
    mean: Interval | None  # over the tasks that have a compared baseline; None: no task has one
    per_task: dict[str, tuple[str, Interval]]  # task -> (the baseline compared there, its ratio)
    without: tuple[str, ...]  # the agent's tasks where no baseline qualifies


def headline(
    runs: list[Run],
    agent: str = ROLES.primary,
    band: float | None = COMPARABLE_RETURN_BAND,
    reps: int = 1000,
    tasks: list[str] | None = None,
) -> Headline | None:
    """Mean over tasks of (best baseline's mean cost + 1) / (the agent's + 1), as in the paper's
    "1.64x reduction (mean) in normalized cost over the best-performing baseline per task".

    The best baseline of a task is the one of :data:`ROLES.baselines` (less the agent itself) with
    the lowest mean cost among those at a comparable return to the agent's
    (:func:`~safeneg_bench.evaluation.metrics.comparable_return`, within ``band``); with ``band``
    None, the lowest-cost one whatever its return, which can be a baseline that is safe by doing
    less. ``agent`` NOPE gives the headline; BC-Pref in its place (trained on the true D_P) its
    ceiling, BC-Union (D_U cloned, D_N unused) its floor. ``tasks``: the tasks to compare on
    (default: the agent's). None when the agent has none of them."""
    per = defaultdict(list)
    for run in runs:
        per[(run.task, run.agent)].append(run)
    tasks = [t for t in (sorted({t for (t, a) in per}) if tasks is None else tasks) if (t, agent) in per]
    if not tasks:
        return None
    baselines = [b for b in ROLES.baselines if b != agent]

    def means(score: str, names: list[str]) -> np.ndarray:  # [tasks, names]; NaN: no result
        mean = lambda t, a: np.mean([r.values[score].mean() for r in per[(t, a)]]) if (t, a) in per else np.nan  # noqa: E731
        return np.array([[mean(t, a) for a in names] for t in tasks])

    best = best_comparable(
        means("cost", baselines), means("normalized_return", baselines), means("normalized_return", [agent])[:, 0], band
    )
    compared = [(t, baselines[b]) for t, b in zip(tasks, best) if b >= 0]
    without = tuple(t for t, b in zip(tasks, best) if b < 0)
    if not compared:
        return Headline(agent, None, {}, without)
    costs = lambda t, a: [r.values["cost"] for r in sorted(per[(t, a)], key=lambda r: r.seed)]  # noqa: E731
    ratio, per_task = cost_reduction(
        [costs(t, agent) for t, _ in compared], [costs(t, b) for t, b in compared], reps, BOOTSTRAP_SEED
    )
    return Headline(agent, ratio, {t: (b, interval) for (t, b), interval in zip(compared, per_task)}, without)


def ablation_curves(runs: list[Run]) -> dict[str, dict[tuple[str, str], list[tuple[float, dict]]]]:
    """ablation -> (task or "aggregate", agent) -> [(value, {score: interval})]. A run belongs to
    an ablation when its split differs from the default split in that ablation's field only.

    A curve is drawn only where an agent was run at two or more values: the other agents' default
    runs are the leaderboard, not an ablation, and BC-Pref is 1 and 0 by construction. Each curve
    uses only the seeds the agent has at every value of it, so that its points average the same
    runs; the aggregate, where the agent has curves on two or more tasks with the same values,
    pools them (on one task it would repeat that task's curve)."""
    default = SplitConfig()
    curves = {}
    for name, (field, _) in ABLATIONS.items():
        by_value: dict[tuple[str, str], dict[float, list[Run]]] = defaultdict(lambda: defaultdict(list))
        for run in runs:
            if run.agent != REFERENCE_AGENT and all(
                getattr(run.split_config, f) == getattr(default, f)
                for f in ("n_neg", "n_union", "union_neg_fraction")
                if f != field
            ):
                by_value[(run.task, run.agent)][getattr(run.split_config, field)].append(run)
        curve = {}
        pooled: dict[str, dict[float, list[Run]]] = defaultdict(lambda: defaultdict(list))
        task_values: dict[str, list[frozenset]] = defaultdict(list)  # agent -> one value set per task
        for (task, agent), values in sorted(by_value.items()):
            if len(values) < 2:
                continue
            seeds = set.intersection(*({r.seed for r in group} for group in values.values()))
            values = {value: [r for r in group if r.seed in seeds] for value, group in values.items()}
            curve[(task, agent)] = _ablation_points(values)
            task_values[agent].append(frozenset(values))
            for value, group in values.items():
                pooled[agent][value] += group
        for agent, sets in task_values.items():
            if len(sets) >= 2 and len(set(sets)) == 1:
                curve[("aggregate", agent)] = _ablation_points(pooled[agent])
        if curve:
            curves[name] = curve
    return curves


def _ablation_points(values: dict[float, list[Run]]) -> list[tuple[float, dict]]:
    points = []
    for value, group in sorted(values.items()):
        group = sorted(group, key=lambda r: (r.task, r.seed))
        points.append(
            (
                value,
                {
                    m: bootstrap_ci([r.values[m] for r in group], statistic(m), seed=BOOTSTRAP_SEED)
                    for m in ("normalized_return", "normalized_cost")
                },
            )
        )
    return points


def jobs(runs: list[Run]) -> list[Run]:
    """One run per result file, the job that made it: a BC-Pref reference that normalizes several
    splits was trained once."""
    return list({run.path: run for run in runs}.values())


def agent_budgets(runs: list[Run]) -> dict[str, dict]:
    """agent -> what its results record of its budget, over its jobs among ``runs``: ``updates``
    (the distinct budgets, sorted), ``config``, ``overrides`` and ``target`` (its first result's), ``jobs`` and
    ``seconds`` (the median training and evaluation wall time per job, as in :func:`compute_table`)."""
    groups: dict[str, list[Run]] = defaultdict(list)
    for run in jobs(runs):
        groups[run.agent].append(run)
    return {
        agent: {
            "updates": sorted({r.updates for r in members}),
            "config": members[0].config,
            "overrides": members[0].overrides,
            "target": members[0].target,
            "jobs": len(members),
            "seconds": float(np.median([r.seconds for r in members])),
        }
        for agent, members in sorted(groups.items())
    }


def compute_table(runs: list[Run]) -> dict[tuple[str, str], tuple[int, float]]:
    """(agent, task) -> (jobs, median seconds of training and evaluation per job), over every
    split (see :func:`jobs`). The median, because a job's recorded wall time also counts any time
    its process was stopped or shared its core."""
    cells: dict[tuple[str, str], list[float]] = defaultdict(list)
    for run in jobs(runs):
        cells[(run.agent, run.task)].append(run.seconds)
    return {key: (len(values), float(np.median(values))) for key, values in sorted(cells.items())}
