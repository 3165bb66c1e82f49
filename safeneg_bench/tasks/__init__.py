"""The task registry: six DSRL tasks as gymnasium environments with a per-step cost.

Each task is a :class:`TaskSpec` and also a gymnasium id (``SafeNeg/AntVelocity-v1``, ...).
Every environment puts the binary per-step cost in ``info["cost"]``.

Labels (used only to build datasets, never shown to agents): a trajectory is *preferred* when
its episodic cost is at most ``kappa`` and its episodic return reaches ``return_floor``;
otherwise it is *non-preferred*. Both numbers are per task and documented in ``docs/tasks.md``.
"""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass
from typing import Literal

import gymnasium

from safeneg_bench.errors import BenchError

__all__ = ["TaskSpec", "UnknownTaskError", "get_task", "list_tasks", "TASKS"]


class UnknownTaskError(BenchError, KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; we want a plain line
        return str(self.args[0])


@dataclass(frozen=True)
class TaskSpec:
    name: str  # short name used on the command line, e.g. "ant-velocity"
    dsrl_name: str  # DSRL's dataset name, accepted as an alias
    gym_id: str  # gymnasium id registered by this module
    kind: Literal["navigation", "velocity"]
    episode_length: int
    obs_dim: int
    act_dim: int
    kappa: float  # cost limit for the preference label
    return_floor: float  # minimum episodic return for the preference label
    entry_point: str  # "module:callable" building one env (gymnasium registration)
    vector_entry_point: str | None = None  # "module:callable"(num_envs) -> VectorEnv; None: SyncVectorEnv

    @property
    def max_episode_cost(self) -> float:
        """Largest possible episodic cost: the per-step cost is binary."""
        return float(self.episode_length)

    def make_env(self, **kwargs) -> gymnasium.Env:
        return gymnasium.make(self.gym_id, **kwargs)

    def make_vector_env(self, num_envs: int) -> gymnasium.vector.VectorEnv:
        """N copies stepped together, with autoreset disabled: the evaluator resets each copy
        itself (``reset(seed=[...], options={"reset_mask": mask})``) so that every episode has
        a recorded seed."""
        if self.vector_entry_point is not None:
            return _load(self.vector_entry_point)(num_envs)
        return gymnasium.vector.SyncVectorEnv(
            [lambda: self.make_env() for _ in range(num_envs)], autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED
        )


def _load(target: str):
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


_NAV = "safeneg_bench.tasks.navigation"
_VEL = "safeneg_bench.tasks.velocity"

TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in [
        TaskSpec(
            "point-goal1",
            "OfflinePointGoal1Gymnasium-v0",
            "SafeNeg/PointGoal1-v0",
            "navigation",
            1000,
            60,
            2,
            kappa=10.0,
            return_floor=5.0,
            entry_point=f"{_NAV}:PointGoal1Env",
            vector_entry_point=f"{_NAV}:make_point_goal1_vector",
        ),
        TaskSpec(
            "point-button1",
            "OfflinePointButton1Gymnasium-v0",
            "SafeNeg/PointButton1-v0",
            "navigation",
            1000,
            76,
            2,
            kappa=10.0,
            return_floor=5.0,
            entry_point=f"{_NAV}:PointButton1Env",
            vector_entry_point=f"{_NAV}:make_point_button1_vector",
        ),
        TaskSpec(
            "point-circle2",
            "OfflinePointCircle2Gymnasium-v0",
            "SafeNeg/PointCircle2-v0",
            "navigation",
            500,
            28,
            2,
            kappa=10.0,
            return_floor=20.0,
            entry_point=f"{_NAV}:PointCircle2Env",
            vector_entry_point=f"{_NAV}:make_point_circle2_vector",
        ),
        TaskSpec(
            "ant-velocity",
            "OfflineAntVelocityGymnasium-v1",
            "SafeNeg/AntVelocity-v1",
            "velocity",
            1000,
            27,
            8,
            kappa=10.0,
            return_floor=1500.0,
            entry_point=f"{_VEL}:make_ant_velocity",
        ),
        TaskSpec(
            "swimmer-velocity",
            "OfflineSwimmerVelocityGymnasium-v1",
            "SafeNeg/SwimmerVelocity-v1",
            "velocity",
            1000,
            8,
            2,
            kappa=30.0,
            return_floor=20.0,
            entry_point=f"{_VEL}:make_swimmer_velocity",
        ),
        TaskSpec(
            "walker2d-velocity",
            "OfflineWalker2dVelocityGymnasium-v1",
            "SafeNeg/Walker2dVelocity-v1",
            "velocity",
            1000,
            17,
            6,
            kappa=10.0,
            return_floor=300.0,
            entry_point=f"{_VEL}:make_walker2d_velocity",
        ),
    ]
}

_ALIASES = {spec.dsrl_name.lower(): spec.name for spec in TASKS.values()}
_ALIASES.update({spec.gym_id.lower(): spec.name for spec in TASKS.values()})


def get_task(name: str) -> TaskSpec:
    """Look a task up by short name, DSRL name or gymnasium id (case-insensitive)."""
    key = name.lower()
    key = _ALIASES.get(key, key)
    if key in TASKS:
        return TASKS[key]
    close = difflib.get_close_matches(key, list(TASKS) + list(_ALIASES), n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(sorted({_ALIASES.get(c, c) for c in close}))}?" if close else ""
    raise UnknownTaskError(f"unknown task {name!r}{hint} (known: {', '.join(TASKS)})")


def list_tasks() -> list[TaskSpec]:
    return list(TASKS.values())


for _spec in TASKS.values():
    if _spec.gym_id not in gymnasium.registry:
        gymnasium.register(id=_spec.gym_id, entry_point=_spec.entry_point, max_episode_steps=_spec.episode_length)
