"""The ``leaderboard`` command's options, apart from the leaderboard's modules: the command line
builds its parser from them without importing those."""

from __future__ import annotations

from dataclasses import dataclass

from safeneg_bench.options import comma_list, count, nonempty_path, option
from safeneg_bench.profiles import PROFILES


@dataclass(frozen=True)
class BoardOptions:
    runs: str = option("runs", "the result store", type=nonempty_path)
    out: str = option("leaderboards", "the board's folder (README.md and figures) or a .md file", type=nonempty_path)
    profile: str | None = option(
        None, "the profile ranked (default: the most common among the results)", choices=list(PROFILES)
    )
    verified: bool = option(
        False,
        "replay every result from its checkpoint first; refuse the board if one does not replay",
        action="store_true",
    )
    agents: tuple[str, ...] | None = option(
        None, "comma-separated agents to rank (default: every agent with results)", type=comma_list
    )
    complete_only: bool = option(
        False,
        "leave agents without the (task, seed) results most agents have out of the aggregates",
        action="store_true",
    )
    bootstrap_resamples: int | None = option(
        None,
        "resamples of the cross-task rliable intervals (default: the ranked profile's, 1000 as the paper; smoke's 100)",
        type=count(1),
    )
