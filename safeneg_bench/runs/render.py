"""A video of one evaluation episode of a result (``safeneg-bench render``): its agent, in a
process of its own, loaded from the checkpoint beside the result, plays the episode's seed in a
rendering environment (:mod:`safeneg_bench.evaluation.video`). Call
:func:`~safeneg_bench.evaluation.video.prepare_gl` before mujoco is imported.
"""

from __future__ import annotations

import os
from pathlib import Path

from safeneg_bench.agents.process import AgentProcess
from safeneg_bench.errors import BenchError
from safeneg_bench.evaluation.rollout import Episode
from safeneg_bench.evaluation.traces import EVALUATION_BATCH
from safeneg_bench.evaluation.video import check_video_format, render_frames, write_video
from safeneg_bench.runs.results import read_result
from safeneg_bench.tasks import get_task


def render_result(
    result_path: str | os.PathLike, episode: int, out: str | os.PathLike, every: int = 2, size: int = 320
) -> tuple[Path, Episode, Episode]:
    """Video of evaluation episode ``episode`` of a result: its agent, in a process of its own,
    loaded from the checkpoint beside the result. Returns (video, episode played, episode recorded)."""
    result_path = Path(result_path)
    check_video_format(Path(out))
    result = read_result(result_path)
    if result.status != "ok":
        raise BenchError(f"{result_path}: a failed result has no episodes to render")
    if not 0 <= episode < len(result.episodes):
        raise BenchError(f"{result_path}: --episode {episode}, expected 0 to {len(result.episodes) - 1}")
    checkpoint = result_path.with_name(result.checkpoint or "")
    if not result.checkpoint or not checkpoint.is_file():
        raise BenchError(f"{result_path}: its checkpoint {checkpoint.name!r} is not beside it")
    spec = get_task(result.task)
    recorded = result.episodes[episode]
    with AgentProcess(result.agent_target, result.overrides) as agent:  # agent code stays out of this process
        agent.load(checkpoint)
        # the evaluation's batch shape; its first episodes ran in the rows of their index
        batch = max(1, min(EVALUATION_BATCH, len(result.episodes)))
        frames, played, fps = render_frames(
            agent.act, spec, recorded.seed, batch=batch, row=episode if episode < batch else 0, every=every, size=size
        )
    return write_video(out, frames, fps), played, recorded
