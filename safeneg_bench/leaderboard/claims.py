"""What a result claims of its agent, checked against what the harness knows before it is ranked.

A result file is text: anyone can edit one. :func:`~safeneg_bench.leaderboard.store.load_runs`
already refuses a file whose path is not its identity, whose episodes are not its seed's paired
evaluation seeds, or whose pool differs from its pool's; here the claims the board would
otherwise take on trust:

- the agent's name against its target: a registered name must carry its registered target (or
  the same class by another path: its file's path for its installed module), a registered
  target one of its registered names (a copy of BC-Union's results relabelled
  ``mystery`` is refused), and any other target the name its class declares;
- ``updates`` against the budget the class declares for the result's profile;
- ``overrides`` against the config the result records;
- the learning curve: points in order within the budget, the last one the result's own episodes.

Each refusal is a :class:`ResultError` of one line naming the file. An agent whose code is not
here to ask (a file agent moved, a package not installed) cannot be checked: :func:`check_claims`
says so and the board says it in one line.
"""

from __future__ import annotations

from pathlib import Path

from safeneg_bench.agents.registry import declaration, same_class
from safeneg_bench.runs.results import Result, ResultError


def check_claims(path: Path, result: Result, registered: dict[str, str]) -> bool:
    """Refuse a result whose claims contradict the harness; True when its agent could be checked
    (``registered``: the registry's names and their targets)."""
    if result.agent in registered:
        if not same_class(registered[result.agent], result.agent_target):
            raise ResultError(
                f"{path}: agent {result.agent!r} is {registered[result.agent]!r}, but the result names"
                f" target {result.agent_target!r}"
            )
    else:
        names = sorted(name for name, target in registered.items() if target == result.agent_target)
        if names:
            raise ResultError(
                f"{path}: agent {result.agent!r} names the target of {' and '.join(names)}"
                f" ({result.agent_target}); its results are ranked under that name"
            )
    declared = declaration(result.agent_target)
    if declared is not None and result.agent not in registered and declared["name"] != result.agent:
        raise ResultError(
            f"{path}: agent {result.agent!r}, but its class {result.agent_target!r} is named {declared['name']!r}"
        )
    if declared is not None and result.updates != declared["updates_per_profile"].get(result.profile):
        raise ResultError(
            f"{path}: updates = {result.updates}, but {result.agent} trains"
            f" {declared['updates_per_profile'].get(result.profile)} updates at the {result.profile} profile"
        )
    for key, value in result.overrides.items():
        if result.config.get(key) != value:
            raise ResultError(
                f"{path}: override {key} = {value!r}, but its config records {key} = {result.config.get(key)!r}"
            )
    _check_curve(path, result)
    return declared is not None


def _check_curve(path: Path, result: Result) -> None:
    if not result.curve:
        return
    updates = [point["update"] for point in result.curve]
    if updates != sorted(set(updates)) or updates[0] < 1 or updates[-1] != result.updates:
        raise ResultError(
            f"{path}: curve at updates {updates}, expected increasing points ending at its {result.updates} updates"
        )
    last = result.curve[-1]
    if last["returns"] != [e.ret for e in result.episodes] or last["costs"] != [e.cost for e in result.episodes]:
        raise ResultError(f"{path}: the curve's last point is not the result's own episodes")
