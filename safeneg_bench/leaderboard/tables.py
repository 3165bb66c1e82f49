"""Leaderboard numbers, recomputed from the episodes in the result files.

For each (task, agent): normalized return, normalized cost and normalized CVaR20 cost, plus raw
return, raw cost and DSRL's cost / kappa, each with a 95% two-level bootstrap CI over seeds and
episodes (1000 resamples). Normalization uses, per seed, the BC-Pref result of the same task,
pool, D_P, profile and seed, the pool's minimum episodic return and the task's cost limits.

Across tasks, rliable (Agarwal et al., NeurIPS 2021): mean and IQM of per-run scores with
stratified-bootstrap CIs, and the probability of improvement of NOPE over each baseline. The
paper's headline (Venula et al., Fig. 2) is the mean over tasks of best baseline's cost / NOPE's
cost; see :func:`headline`.
"""

from __future__ import annotations

import os
from collections import Counter, defaultdict
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path

import numpy as np

from safeneg_bench.agents.registry import ROLES, list_agents
from safeneg_bench.data import SplitConfig
from safeneg_bench.data.sources import cached_pool_hash
from safeneg_bench.evaluation.metrics import (
    COMPARABLE_RETURN_BAND,
    SCORES,
    best_comparable,
    bootstrap_ci,
    cost_reduction,
    episode_scores,
    statistic,
)
from safeneg_bench.evaluation.rollout import evaluation_base_seed
from safeneg_bench.leaderboard.claims import check_claims
from safeneg_bench.profiles import get_profile
from safeneg_bench.runs.ablations import ABLATIONS
from safeneg_bench.runs.results import (
    REFERENCE_AGENT,
    Identity,
    Result,
    ResultError,
    find_results,
    preferred_key,
    read_result,
)
from safeneg_bench.tasks import get_task

BOOTSTRAP_SEED = 0
Interval = tuple[float, float, float]  # (point, low, high)


@dataclass(frozen=True)
class Run:
    """One finished result: the per-episode values of every score."""

    agent: str  # the label: name and config overrides
    task: str
    split: str  # pool and split, e.g. "gait-...-n400-seed0/neg50-union500-frac0.5"
    split_config: SplitConfig
    seed: int
    values: dict[str, np.ndarray]  # score -> per-episode values
    # Training + evaluation wall time of the job that made the result; a reference's runs on the
    # other splits it normalizes repeat it (:func:`jobs` counts each job once).
    seconds: float = 0.0
    profile: str = "quick"
    # The learning curve: (fraction of the budget, score -> per-episode values), normalized as the
    # final episodes are; empty for a result without one.
    curve: tuple[tuple[float, dict[str, np.ndarray]], ...] = ()
    # The agent's training log as the result records it ({"update": int, ...} dicts); empty when
    # the agent logs nothing.
    train_log: tuple[dict, ...] = ()
    updates: int = 0  # the job's budget of updates
    # What the store's checks could not do here: "agent" (its code is not here to ask for its
    # name and budget), "pool" (its pool is not built here to compare the content hash with).
    unchecked: tuple[str, ...] = ()
    path: Path | None = None  # the result file it was read from
    target: str = ""  # the agent's class, "module:attr" or "file.py:attr"
    config: dict = dataclass_field(default_factory=dict)  # the agent's config as the result records it


def load_runs(runs_dir: str | os.PathLike) -> list[Run]:
    """Every finished result under runs_dir as :func:`load_store` reads it."""
    return load_store(runs_dir)[0]


def load_store(runs_dir: str | os.PathLike) -> tuple[list[Run], list[Result]]:
    """(runs, failed): every finished result under runs_dir as a run, normalized against its
    BC-Pref reference (same task, pool, D_P, profile and seed), and the failed results, which have
    no episodes to rank. Refused, each with one line naming the file: a file that is not
    a valid result or whose path is not its identity (copies, moved files); episodes that are not
    the paired evaluation seeds of its seed, or fewer or more than its profile's; labels (kappa,
    cost limit, return floor) that are not the task's; a pool hash or minimum return that differs
    from the other results on that pool or from the cached pool file; a result with no reference;
    claims about its agent that the harness can contradict (:mod:`safeneg_bench.leaderboard.claims`)."""
    runs_dir = Path(runs_dir)
    registered = {entry.name: entry.target for entry in list_agents()}
    results, failed, unchecked = [], [], defaultdict(list)
    for path in find_results(runs_dir):
        result = read_result(path)
        if result.status != "ok":
            failed.append(result)
            continue
        _check_result(path, runs_dir, result)
        if not check_claims(path, result, registered):
            unchecked[path].append("agent")
        results.append((path, result))
    if not results:
        raise ResultError(f"{runs_dir}: no finished result files")
    for path in _check_pools(results):
        unchecked[path].append("pool")
    references = {_reference_key(r, preferred_key(r.split)): (p, r) for p, r in results if r.is_reference}
    attached: dict[tuple, set[SplitConfig]] = defaultdict(set)
    runs = []
    for path, result in results:
        if result.is_reference:
            continue
        key = _reference_key(result, preferred_key(result.split))
        if key not in references:
            raise ResultError(
                f"{path}: no BC-Pref result for task {result.task}, pool {result.dataset.key},"
                f" {key[3]}, profile {result.profile}, seed {result.seed}"
            )
        attached[key].add(result.split)
        runs.append(_run(result, result.split, references[key][1], tuple(unchecked[path]), path))
    for key, (path, reference) in references.items():  # on its own split, and on each split that used it
        for split in sorted({reference.split} | attached[key], key=lambda s: s.key):
            runs.append(_run(reference, split, reference, tuple(unchecked[path]), path))
    return runs, failed


def _reference_key(result: Result, preferred: str) -> tuple:
    return (result.task, result.dataset.key, result.dataset.content_hash, preferred, result.profile, result.seed)


def _check_result(path: Path, runs_dir: Path, result: Result) -> None:
    identity = result.identity(result.dataset.key)
    Identity.from_path(path, runs_dir)  # the layout: no copies or stray files
    if identity.path(runs_dir) != path:
        raise ResultError(
            f"{path}: its record says {identity.path(runs_dir).relative_to(runs_dir)}; a result is"
            " ranked only at the path of its identity"
        )
    spec = get_task(result.task)
    # The pool's content hash ignores the labels, so a result made under another kappa or return
    # floor would otherwise be ranked against references labelled the new way.
    for name in ("kappa", "return_floor", "max_episode_cost"):
        if getattr(result.dataset, name) != getattr(spec, name):
            raise ResultError(
                f"{path}: dataset.{name} = {getattr(result.dataset, name)!r}, but {spec.name} now has"
                f" {name} = {getattr(spec, name)!r}; rerun it"
            )
    base = evaluation_base_seed(result.seed)
    expected = [base + i for i in range(get_profile(result.profile).episodes)]
    if [e.seed for e in result.episodes] != expected:
        raise ResultError(
            f"{path}: episode seeds {_seeds(e.seed for e in result.episodes)}, expected the"
            f" {result.profile} profile's {_seeds(expected)}"
        )


def _seeds(seeds) -> str:
    seeds = list(seeds)
    return f"{len(seeds)} seeds {seeds[0]}..{seeds[-1]}" if seeds else "no seeds"


def _check_pools(results: list[tuple[Path, Result]]) -> list[Path]:
    """Every result on one pool names the same content and minimum return, and the cached file's;
    returns the results on pools not built here, whose content hash no file confirms."""
    first: dict[tuple[str, str], tuple[Path, Result]] = {}
    not_built = set()
    for path, result in results:
        key = (result.task, result.dataset.key)
        if key not in first:
            first[key] = (path, result)
            on_disk = cached_pool_hash(*key)
            if on_disk is None:
                not_built.add(key)
            elif on_disk != result.dataset.content_hash:
                raise ResultError(
                    f"{path}: dataset hash {result.dataset.content_hash[:12]} does not match the pool"
                    f" it names, {result.dataset.key} ({on_disk[:12]})"
                )
        other_path, other = first[key]
        for name in ("content_hash", "min_episodic_return"):
            if getattr(result.dataset, name) != getattr(other.dataset, name):
                raise ResultError(f"{path}: dataset.{name} differs from {other_path}'s on the same pool")
    return [path for path, result in results if (result.task, result.dataset.key) in not_built]


def _run(result: Result, split: SplitConfig, reference: Result, unchecked: tuple[str, ...], path: Path) -> Run:
    dataset, spec = result.dataset, get_task(result.task)
    mean = lambda values: float(np.mean(values))  # noqa: E731
    values = episode_scores(
        [e.ret for e in result.episodes],
        [e.cost for e in result.episodes],
        dataset.min_episodic_return,
        mean([e.ret for e in reference.episodes]),
        mean([e.cost for e in reference.episodes]),
        spec.max_episode_cost,
        spec.kappa,
    )
    reference_return, reference_cost = (
        mean([e.ret for e in reference.episodes]),
        mean([e.cost for e in reference.episodes]),
    )
    curve = tuple(
        (
            point["update"] / max(1, result.updates),
            episode_scores(
                point["returns"],
                point["costs"],
                dataset.min_episodic_return,
                reference_return,
                reference_cost,
                spec.max_episode_cost,
                spec.kappa,
            ),
        )
        for point in result.curve
    )
    return Run(
        result.label,
        result.task,
        f"{dataset.key}/{split.key}",
        split,
        result.seed,
        values,
        float(sum(result.wall_time_s.values())),
        result.profile,
        curve,
        result.train_log,
        result.updates,
        unchecked,
        path,
        result.agent_target,
        result.config,
    )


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
    (the distinct budgets, sorted), ``config`` and ``target`` (its first result's), ``jobs`` and
    ``seconds`` (the median training and evaluation wall time per job, as in :func:`compute_table`)."""
    groups: dict[str, list[Run]] = defaultdict(list)
    for run in jobs(runs):
        groups[run.agent].append(run)
    return {
        agent: {
            "updates": sorted({r.updates for r in members}),
            "config": members[0].config,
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
