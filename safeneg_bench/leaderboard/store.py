"""Reading a result store for the leaderboard: every result file checked, joined to its BC-Pref
reference and normalized against it, as :class:`Run` records (:func:`load_store`).

Normalization uses, per seed, the BC-Pref result of the same task, pool, D_P, profile and seed,
the pool's minimum episodic return and the task's cost limits. The scores of the runs are
:mod:`safeneg_bench.leaderboard.tables`'s.
"""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path

import numpy as np

from safeneg_bench.agents.registry import list_agents
from safeneg_bench.data import SplitConfig
from safeneg_bench.data.sources import cached_pool_hash
from safeneg_bench.evaluation.metrics import episode_scores
from safeneg_bench.evaluation.rollout import evaluation_base_seed
from safeneg_bench.leaderboard.claims import check_claims
from safeneg_bench.profiles import get_profile
from safeneg_bench.runs.results import Identity, Result, ResultError, find_results, preferred_key, read_result
from safeneg_bench.tasks import get_task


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
    # The agent's training weights scored against D_U's hidden labels (runs/weight_diagnostics.py);
    # empty for an agent that does not report them.
    weight_diagnostics: dict = dataclass_field(default_factory=dict)
    overrides: dict = dataclass_field(default_factory=dict)  # the config fields --set gave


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
        result.weight_diagnostics,
        result.overrides,
    )
