"""The options of the commands that check finished results (``verify``, ``render``), apart from
their modules: the command line builds its parser from them without importing those."""

from __future__ import annotations

import os
from dataclasses import dataclass

from safeneg_bench.options import count, nonempty_path, option


@dataclass(frozen=True)
class VerifyOptions:
    results: tuple[str, ...] = option((), "result files or folders of them", "results", nargs="+")
    tolerance: float = option(
        0.0, "relative tolerance per return and cost (default 0: exact, as on the CPU)", type=float
    )
    retrain: bool = option(
        False,
        "train each result's job again from its file (pool rebuilt from its recipe) instead of replaying"
        " its checkpoint: for results whose checkpoints are not here; takes their recorded training time",
        action="store_true",
    )
    sample: int | None = option(
        None, "check only this many of the results, drawn at random (with --sample-seed)", type=count(1)
    )
    sample_seed: int = option(0, "the draw of --sample", type=int)
    workers: int = option(
        os.cpu_count() or 1, "replays at a time, each in a fresh process (default: the number of cores)", type=count(1)
    )


@dataclass(frozen=True)
class RenderOptions:
    result: str | None = option(None, "a result file (its checkpoint beside it)", "result", type=nonempty_path)
    out: str | None = option(None, "the video file: FILE.gif or FILE.mp4", type=nonempty_path, required=True)
    episode: int = option(0, "which evaluation episode", type=count(0))
    every: int = option(2, "keep every N-th frame", type=count(1))
    size: int = option(320, "navigation frames' width and height", type=count(16))
