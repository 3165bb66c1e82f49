"""Verifying a result by replay: load its checkpoint, play its evaluation again on the recorded
episode seeds, and compare every episode with the file; or, without its checkpoint, by retraining:
rebuild its pool from the recipe in the file, train its job again and compare the same way.

On the CPU, with one torch thread as job processes use, a replay gives the same numbers bit for
bit, so any difference means the file does not come from its checkpoint (forged episodes,
a swapped checkpoint, edited numbers). A retrain gives them bit for bit on a machine like the
one that trained the result (a seed trains alike in any stack of seeds); on another CPU or a GPU
kernels may round differently, and ``tolerance`` then bounds the relative difference of each
return and cost.

:func:`verify_results` replays each result in a fresh process of its own (and its agent in
another), so that nothing one replay leaves behind can change how the next is checked.
"""

from __future__ import annotations

import math
import random
import statistics
import tempfile
from collections.abc import Iterator
from pathlib import Path

from safeneg_bench import processes
from safeneg_bench.agents.process import AgentError, AgentProcess
from safeneg_bench.agents.registry import AgentEntry, UnknownAgentError, list_agents, resolve_agent
from safeneg_bench.data.sources import DataConfig
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.runs.provenance import cpu_model, provenance
from safeneg_bench.runs.results import Result, ResultError, read_result
from safeneg_bench.runs.runner import Job, RunSettings, run_job
from safeneg_bench.tasks import get_task


def recorded_agent(path: Path, result: Result) -> AgentEntry | str:
    """The agent a result came from (its registered name, else the file or module it names), or
    one line saying why not: unknown here, or the name now means other code than the result's."""
    known = {e.name for e in list_agents()}
    try:
        entry = resolve_agent(result.agent if result.agent in known else result.agent_target)
    except UnknownAgentError as err:
        return f"{path}: {err}"
    if entry.target != result.agent_target:
        return f"{path}: agent {result.agent!r} is now {entry.target!r}; the result came from {result.agent_target!r}"
    return entry


def _finished_result(path: Path, verb: str) -> Result | str:
    """The result at ``path``, or why there is nothing to ``verb`` (unreadable, or failed)."""
    try:
        result = read_result(path)
    except ResultError as err:
        return str(err)
    return result if result.status == "ok" else f"{path}: a failed result has nothing to {verb}"


def verify_result(path: str | Path, tolerance: float = 0.0) -> str | None:
    """None when the result replays, else a one-line reason."""
    path = Path(path)
    result = _finished_result(path, "replay")
    if isinstance(result, str):
        return result
    checkpoint = path.with_name(result.checkpoint or "")
    if not result.checkpoint or not checkpoint.is_file():
        return f"{path}: its checkpoint {checkpoint.name!r} is not beside it"
    entry = recorded_agent(path, result)
    if isinstance(entry, str):
        return entry
    try:
        with AgentProcess(entry.target, result.overrides) as agent:  # agent code stays out of this process
            agent.load(checkpoint)
            replay = evaluate(
                agent.act, get_task(result.task), episodes=len(result.episodes), base_seed=result.episodes[0].seed
            )
    except (AgentError, ValueError, OSError) as err:
        return f"{path}: replay failed ({type(err).__name__}: {str(err).strip().splitlines()[0] if str(err) else ''})"
    return compare_episodes(path, result, replay, tolerance, "replays")


def compare_episodes(path: Path, result: Result, played_episodes, tolerance: float, verb: str) -> str | None:
    """None when every played episode is the recorded one (exactly, or within ``tolerance``)."""
    for recorded, played in zip(result.episodes, played_episodes):
        same = (
            recorded.seed == played.seed
            and recorded.length == played.length
            and all(
                math.isclose(a, b, rel_tol=tolerance, abs_tol=0.0) if tolerance else a == b
                for a, b in ((recorded.ret, played.ret), (recorded.cost, played.cost))
            )
        )
        if not same:
            return (
                f"{path}: episode seed {recorded.seed} {verb} as return {played.ret:.6g}, cost {played.cost:.6g},"
                f" length {played.length}; the file says {recorded.ret:.6g}, {recorded.cost:.6g}, {recorded.length}"
            )
    return None


def retrain_result(path: str | Path, tolerance: float = 0.0) -> str | None:
    """None when the result's job, trained again from what its file records (agent, overrides,
    task, split, seed, profile, pool recipe), gives its episodes; else a one-line reason. It takes
    the result's recorded training time again, and builds its pool if the cache lacks it."""
    path = Path(path)
    result = _finished_result(path, "retrain")
    if isinstance(result, str):
        return result
    entry = recorded_agent(path, result)
    if isinstance(entry, str):
        return entry
    dataset = result.dataset
    if dataset.file:
        return f"{path}: trained on the pool file {dataset.file!r}; a retrain rebuilds pools from recipes only"
    data = DataConfig(source=dataset.source, n_trajectories=dataset.n_trajectories, pool_seed=dataset.pool_seed)
    pool = data.pool(result.task)
    if pool.content_hash != dataset.content_hash:
        return (
            f"{path}: its pool rebuilt from its recipe ({dataset.source}, {dataset.n_trajectories} trajectories,"
            f" seed {dataset.pool_seed}) hashes {pool.content_hash[:12]}, the file says {dataset.content_hash[:12]}"
        )
    job = Job(entry.name, result.task, result.seed, result.split, tuple(sorted(result.overrides.items())), entry)
    with tempfile.TemporaryDirectory(prefix="safeneg-retrain-") as out:
        settings = RunSettings(Path(out), result.profile, result.device, data, episodes=len(result.episodes))
        retrained = run_job(job, settings)
    if retrained.status != "ok":
        return f"{path}: the retrain failed ({retrained.reason})"
    if retrained.updates != result.updates:
        return f"{path}: the retrain took {retrained.updates} updates, the file says {result.updates}"
    mismatch = compare_episodes(path, result, retrained.episodes, tolerance, "retrains")
    if mismatch is None:
        return None

    def means(episodes) -> str:
        return f"{statistics.fmean(e.ret for e in episodes):.2f} / {statistics.fmean(e.cost for e in episodes):.2f}"

    # Another CPU or library build rounds torch's kernels differently, and a training amplifies it:
    # what a reader can still weigh is how far the retrained agent is from the recorded one.
    trained_on = result.provenance.get("cpu", "a CPU it does not record")
    trained_torch, here_torch = result.provenance["versions"].get("torch"), provenance()["versions"].get("torch")
    return (
        f"{mismatch}; mean return / cost over the {len(result.episodes)} episodes: retrained"
        f" {means(retrained.episodes)}, the file {means(result.episodes)} (trained on {trained_on}, torch"
        f" {trained_torch}; retrained on {cpu_model()}, torch {here_torch})"
    )


def sample_results(paths: list[Path], count: int, seed: int = 0) -> list[Path]:
    """``count`` of the paths drawn without replacement (all of them if there are fewer), in
    their given order; the same seed draws the same ones."""
    if count >= len(paths):
        return list(paths)
    chosen = set(random.Random(seed).sample(range(len(paths)), count))
    return [path for i, path in enumerate(paths) if i in chosen]


def _check_in_own_process(path: Path, tolerance: float, retrain: bool) -> str | None:
    import torch

    torch.set_num_threads(1)  # as in a job process: the same kernels, the same numbers
    return (retrain_result if retrain else verify_result)(path, tolerance)


def verify_results(
    paths: list[Path], tolerance: float = 0.0, workers: int = 1, retrain: bool = False
) -> Iterator[tuple[Path, str | None]]:
    """(path, None or the reason) for each result in order, each replayed (or retrained) in a
    fresh process."""
    with processes.executor(max(1, workers), max_tasks_per_child=1) as pool:
        futures = [pool.submit(_check_in_own_process, Path(path), tolerance, retrain) for path in paths]
        for path, future in zip(paths, futures):
            yield Path(path), future.result()
