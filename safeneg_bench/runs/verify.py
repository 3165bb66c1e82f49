"""Verifying a result by replay: load its checkpoint, play its evaluation again on the recorded
episode seeds, and compare every episode with the file.

On the CPU, with one torch thread as job processes use, a replay gives the same numbers bit for
bit, so any difference means the file does not come from its checkpoint (forged episodes,
a swapped checkpoint, edited numbers). On a GPU kernels may differ between runs; ``tolerance``
then bounds the relative difference of each return and cost.

:func:`verify_results` replays each result in a fresh process of its own (and its agent in
another), so that nothing one replay leaves behind can change how the next is checked.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

from safeneg_bench import processes
from safeneg_bench.agents.process import AgentError, AgentProcess
from safeneg_bench.agents.registry import UnknownAgentError, list_agents, resolve_agent
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.runs.results import ResultError, read_result
from safeneg_bench.tasks import get_task


def verify_result(path: str | Path, tolerance: float = 0.0) -> str | None:
    """None when the result replays, else a one-line reason."""
    path = Path(path)
    try:
        result = read_result(path)
    except ResultError as err:
        return str(err)
    if result.status != "ok":
        return f"{path}: a failed result has nothing to replay"
    checkpoint = path.with_name(result.checkpoint or "")
    if not result.checkpoint or not checkpoint.is_file():
        return f"{path}: its checkpoint {checkpoint.name!r} is not beside it"
    try:
        known = {e.name for e in list_agents()}  # a registered name, else the file or module it came from
        entry = resolve_agent(result.agent if result.agent in known else result.agent_target)
        if entry.target != result.agent_target:
            return (
                f"{path}: agent {result.agent!r} is now {entry.target!r}; the result came from {result.agent_target!r}"
            )
        with AgentProcess(entry.target, result.overrides) as agent:  # agent code stays out of this process
            agent.load(checkpoint)
            replay = evaluate(
                agent.act, get_task(result.task), episodes=len(result.episodes), base_seed=result.episodes[0].seed
            )
    except (UnknownAgentError, AgentError, ValueError, OSError) as err:
        return f"{path}: replay failed ({type(err).__name__}: {str(err).strip().splitlines()[0] if str(err) else ''})"
    for recorded, played in zip(result.episodes, replay):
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
                f"{path}: episode seed {recorded.seed} replays as return {played.ret:.6g}, cost {played.cost:.6g},"
                f" length {played.length}; the file says {recorded.ret:.6g}, {recorded.cost:.6g}, {recorded.length}"
            )
    return None


def _replay_in_own_process(path: Path, tolerance: float) -> str | None:
    import torch

    torch.set_num_threads(1)  # as in a job process: the same kernels, the same numbers
    return verify_result(path, tolerance)


def verify_results(paths: list[Path], tolerance: float = 0.0, workers: int = 1) -> Iterator[tuple[Path, str | None]]:
    """(path, None or the reason) for each result in order, each replayed in a fresh process."""
    with processes.executor(max(1, workers), max_tasks_per_child=1) as pool:
        futures = [pool.submit(_replay_in_own_process, Path(path), tolerance) for path in paths]
        for path, future in zip(paths, futures):
            yield Path(path), future.result()
