"""Leaderboard numbers, recomputed from the episodes in the result files.

For each (task, agent): normalized return, normalized cost and normalized CVaR20 cost, plus raw
return, raw cost and DSRL's cost / kappa, each with a 95% two-level bootstrap CI over seeds and
episodes (1000 resamples). Normalization uses, per seed, the BC-Pref result of the same task,
pool, split and seed, and the pool's minimum episodic return recorded in the result.

Across tasks, rliable (Agarwal et al., NeurIPS 2021): mean and IQM of per-run scores with
stratified-bootstrap CIs, and the probability of improvement of NOPE over each baseline. The
paper's headline (Venula et al., Fig. 2) is the mean over tasks of best baseline's cost / NOPE's
cost; see :func:`headline`.
"""

from __future__ import annotations

import os
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safeneg_bench.data import SplitConfig
from safeneg_bench.evaluation.metrics import (
    SCORES,
    bootstrap_ci,
    bootstrap_distribution,
    episode_scores,
    percentile_interval,
    statistic,
)
from safeneg_bench.runs.ablations import ABLATIONS
from safeneg_bench.runs.runner import cached_pool_hash
from safeneg_bench.runs.store import ResultError, find_results, read_result, split_key
from safeneg_bench.tasks import get_task

REFERENCE_AGENT = "bc-pref"
PRIMARY_AGENT = "nope"
BASELINES = ("bc-union", "dwbc", "safedice", "ipl")
BOOTSTRAP_SEED = 0
Interval = tuple[float, float, float]  # (point, low, high)


@dataclass(frozen=True)
class Run:
    """One finished result: the per-episode values of every score."""

    agent: str
    task: str
    split: str  # pool and split, e.g. "gait-...-n400-seed0/neg50-union500-frac0.5"
    split_config: SplitConfig
    seed: int
    values: dict[str, np.ndarray]  # score -> per-episode values
    seconds: float = 0.0  # training + evaluation wall time of the job (0 for a shared reference)


def load_runs(runs_dir: str | os.PathLike) -> list[Run]:
    """Every finished result under runs_dir, normalized against its BC-Pref reference. A file
    whose metrics do not match its episodes, whose schema is unknown, whose labels (kappa, return
    floor) are not the task's, or whose dataset differs from its reference's or from the cached
    pool it names is refused with its path."""
    records = []
    for path in find_results(runs_dir):
        record = read_result(path)
        if record["status"] == "ok":
            on_disk = cached_pool_hash(record)
            if on_disk is not None and on_disk != record["dataset"]["content_hash"]:
                raise ResultError(f"{path}: dataset hash {record['dataset']['content_hash'][:12]} does not match the"
                                  f" pool it names, {record['dataset']['key']} ({on_disk[:12]})")
            _check_labels(path, record)
            records.append((path, record))
    if not records:
        raise ResultError(f"{runs_dir}: no finished result files")
    references = {(r["task"], split_key(r), r["seed"]): (p, r) for p, r in records if r["agent"] == REFERENCE_AGENT}
    runs = []
    for path, record in records:
        key = (record["task"], split_key(record), record["seed"])
        if key not in references:
            raise ResultError(f"{path}: no BC-Pref result for task {key[0]}, split {key[1]}, seed {key[2]}")
        ref_path, ref = references[key]
        if ref["dataset"]["content_hash"] != record["dataset"]["content_hash"]:
            raise ResultError(f"{path}: dataset hash {record['dataset']['content_hash'][:12]} differs from its"
                              f" BC-Pref reference {ref_path} ({ref['dataset']['content_hash'][:12]})")
        runs.append(_run(record, ref))
    return runs


def _check_labels(path: Path, record: dict) -> None:
    """The pool's content hash ignores the labels, so a result made under another kappa or return
    floor would otherwise be ranked against references labelled the new way."""
    spec = get_task(record["task"])
    for field in ("kappa", "return_floor"):
        recorded = record["dataset"].get(field)
        if recorded != getattr(spec, field):
            raise ResultError(f"{path}: dataset.{field} = {recorded!r}, but {spec.name} now labels with"
                              f" {field} = {getattr(spec, field)!r}; rerun it")


def _run(record: dict, reference: dict) -> Run:
    mean = lambda key, r: float(np.mean([e[key] for e in r["episodes"]]))  # noqa: E731
    dataset = record["dataset"]
    values = episode_scores([e["return"] for e in record["episodes"]], [e["cost"] for e in record["episodes"]],
                            dataset["min_episodic_return"], mean("return", reference), mean("cost", reference),
                            dataset["max_episode_cost"], dataset["kappa"])
    seconds = 0.0 if "shared_from" in record else float(sum(record.get("wall_time_s", {}).values()))
    return Run(record["agent"], record["task"], split_key(record), SplitConfig(**record["split"]),
               int(record["seed"]), values, seconds)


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


def task_table(runs: list[Run]) -> dict[tuple[str, str, str], dict]:
    """(task, split, agent) -> score -> (point, low, high), plus "seeds"."""
    groups: dict[tuple[str, str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.task, run.split, run.agent)].append(run)
    table = {}
    for key, members in sorted(groups.items()):
        members.sort(key=lambda r: r.seed)
        table[key] = {m: bootstrap_ci([r.values[m] for r in members], statistic(m), seed=BOOTSTRAP_SEED)
                      for m in SCORES}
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
    seeds = sorted(s for s in {s for cells in per.values() for (_, s) in cells}
                   if all((t, s) in cells for cells in per.values() for t in tasks))
    matrices = {agent: np.array([[cells[(t, s)] for t in tasks] for s in seeds]) for agent, cells in per.items()
                if tasks and seeds and all((t, s) in cells for t in tasks for s in seeds)}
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
    return {agent: {name: (float(points[agent][i]), float(intervals[agent][0, i]), float(intervals[agent][1, i]))
                    for i, name in enumerate(functions)} for agent in scores}


def probability_of_improvement(runs: list[Run], score: str, lower_is_better: bool,
                               reps: int = 1000) -> dict[str, Interval]:
    """baseline -> P(NOPE better than the baseline on a random task), rliable's estimator."""
    from rliable import library as rly
    from rliable import metrics as rly_metrics

    _, scores = score_matrices(runs, score)
    if PRIMARY_AGENT not in scores:
        return {}
    sign = -1.0 if lower_is_better else 1.0
    pairs = {b: (sign * scores[PRIMARY_AGENT], sign * scores[b]) for b in BASELINES if b in scores}
    if not pairs:
        return {}
    np.random.seed(BOOTSTRAP_SEED)
    points, intervals = rly.get_interval_estimates(pairs, rly_metrics.probability_of_improvement, reps=reps)
    return {b: (float(np.squeeze(points[b])), float(np.ravel(intervals[b])[0]), float(np.ravel(intervals[b])[1]))
            for b in pairs}


def headline(runs: list[Run], reps: int = 1000,
             at_nope_return: bool = False) -> tuple[Interval, dict[str, str]] | None:
    """Mean over tasks of (best baseline's mean cost / NOPE's mean cost), as in the paper's
    "1.64x reduction (mean) in normalized cost over the best-performing baseline per task".

    The best baseline of a task is the one with the lowest mean cost there. Raw episodic costs
    are used, each plus 1 (one unit of cost), because BC-Pref-normalized costs can be zero or
    negative and make the ratio meaningless; on costs well above 1 the two agree. The CI
    resamples seeds, then episodes, independently per agent and task.

    With ``at_nope_return``, a baseline is a candidate on a task only if its mean normalized
    return is at least NOPE's there: the paper's claim is at comparable returns, and otherwise a
    baseline that stands still can be the safest. Tasks without a candidate are left out."""
    per = defaultdict(list)
    for run in runs:
        per[(run.task, run.agent)].append(run)
    mean = lambda t, a, score: np.mean([r.values[score].mean() for r in per[(t, a)]])  # noqa: E731
    tasks = sorted({t for (t, a) in per if a == PRIMARY_AGENT})
    candidates = {t: [b for b in BASELINES if (t, b) in per and (
        not at_nope_return or mean(t, b, "normalized_return") >= mean(t, PRIMARY_AGENT, "normalized_return"))]
        for t in tasks}
    tasks = [t for t in tasks if candidates[t]]
    if not tasks:
        return None
    best = {t: min(candidates[t], key=lambda b: mean(t, b, "cost")) for t in tasks}
    point = float(np.mean([(mean(t, best[t], "cost") + 1) / (mean(t, PRIMARY_AGENT, "cost") + 1) for t in tasks]))
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = lambda t, a: bootstrap_distribution([r.values["cost"] for r in per[(t, a)]], rng=rng, resamples=reps)  # noqa: E731,E501
    estimates = np.mean([(draws(t, best[t]) + 1) / (draws(t, PRIMARY_AGENT) + 1) for t in tasks], axis=0)
    return (point, *percentile_interval(estimates)), best


def ablation_curves(runs: list[Run]) -> dict[str, dict[tuple[str, str], list[tuple[float, dict]]]]:
    """ablation -> (task or "aggregate", agent) -> [(value, {score: interval})]. A run belongs to
    an ablation when its split differs from the default split in that ablation's field only.

    A curve is drawn only where an agent was run at two or more values: the other agents' default
    runs are the leaderboard, not an ablation, and BC-Pref is 1 and 0 by construction. Each curve
    uses only the seeds the agent has at every value of it, so that its points average the same
    runs; the aggregate, where every task's curve has the same values, pools them."""
    default = SplitConfig()
    curves = {}
    for name, (field, _) in ABLATIONS.items():
        by_value: dict[tuple[str, str], dict[float, list[Run]]] = defaultdict(lambda: defaultdict(list))
        for run in runs:
            if run.agent != REFERENCE_AGENT and all(
                    getattr(run.split_config, f) == getattr(default, f)
                    for f in ("n_neg", "n_union", "union_neg_fraction") if f != field):
                by_value[(run.task, run.agent)][getattr(run.split_config, field)].append(run)
        curve = {}
        pooled: dict[str, dict[float, list[Run]]] = defaultdict(lambda: defaultdict(list))
        value_sets: dict[str, set[frozenset]] = defaultdict(set)
        for (task, agent), values in sorted(by_value.items()):
            if len(values) < 2:
                continue
            seeds = set.intersection(*({r.seed for r in group} for group in values.values()))
            values = {value: [r for r in group if r.seed in seeds] for value, group in values.items()}
            curve[(task, agent)] = _ablation_points(values)
            value_sets[agent].add(frozenset(values))
            for value, group in values.items():
                pooled[agent][value] += group
        for agent, sets in value_sets.items():
            if len(sets) == 1:
                curve[("aggregate", agent)] = _ablation_points(pooled[agent])
        if curve:
            curves[name] = curve
    return curves


def _ablation_points(values: dict[float, list[Run]]) -> list[tuple[float, dict]]:
    points = []
    for value, group in sorted(values.items()):
        group = sorted(group, key=lambda r: (r.task, r.seed))
        points.append((value, {m: bootstrap_ci([r.values[m] for r in group], statistic(m), seed=BOOTSTRAP_SEED)
                               for m in ("normalized_return", "normalized_cost")}))
    return points


def compute_table(runs: list[Run]) -> dict[tuple[str, str], tuple[int, float]]:
    """(agent, task) -> (jobs, median seconds of training and evaluation per job), over every
    split. A shared BC-Pref reference is not a job (it trained nothing). The median, because a
    job's recorded wall time also counts any time its process was stopped or shared its core."""
    cells: dict[tuple[str, str], list[float]] = defaultdict(list)
    for run in runs:
        if run.seconds > 0:
            cells[(run.agent, run.task)].append(run.seconds)
    return {key: (len(values), float(np.median(values))) for key, values in sorted(cells.items())}
