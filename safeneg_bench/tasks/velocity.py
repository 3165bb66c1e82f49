"""Velocity-constrained locomotion: gymnasium's MuJoCo Ant / Swimmer / Walker2d (v4) with a cost.

Safety-Gymnasium's velocity tasks (``tasks/safe_velocity/safety_*_velocity_v0.py`` / ``_v1.py``)
subclass gymnasium's v4 environments (``ant_v4.AntEnv``, ``swimmer_v4.SwimmerEnv``,
``walker2d_v4.Walker2dEnv``) with their default arguments, so these are built on the same v4
classes (gymnasium 1.x still ships them): the same models, reset noise, observations and rewards.
- Ant: reward = forward x velocity + healthy reward - control cost; no contact cost (v4's
  ``use_contact_forces`` is False by default, which also keeps the contact forces out of the
  observation: 27 values). Cost = 1 when the planar speed |(vx, vy)| of the torso's centre of
  mass exceeds 2.6222.
- Swimmer: reward = forward x velocity - control cost; observation 8. Cost = 1 when the forward
  x velocity exceeds 0.2282 (v1 overrides v0's planar speed with the x velocity).
- Walker2d: reward = forward x velocity + healthy reward - control cost; observation 17. Cost = 1
  when the forward x velocity exceeds 2.3415.
The velocities are v4's own ``info["x_velocity"]``/``info["y_velocity"]`` (finite differences over
one env step, the same ones Safety-Gymnasium computes). v5 differs: Ant-v5 subtracts a contact cost
by default, Walker2d-v5 gives both feet the same friction; see ``docs/tasks.md``.
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np

# Safety-Gymnasium v1 velocity thresholds (safety_gymnasium/tasks/safe_velocity/safety_*_velocity_v1.py).
ANT_THRESHOLD = 2.6222
SWIMMER_THRESHOLD = 0.2282
WALKER2D_THRESHOLD = 2.3415


class VelocityCost(gymnasium.Wrapper):
    """Adds ``info["cost"] = float(speed > threshold)`` to a gymnasium MuJoCo locomotion env.

    ``planar`` measures speed as the norm of the (x, y) velocity (Ant); otherwise the forward x
    velocity (Swimmer, Walker2d), as Safety-Gymnasium does.
    """

    def __init__(self, env: gymnasium.Env, threshold: float, planar: bool):
        super().__init__(env)
        self.threshold = threshold
        self.planar = planar

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.planar:
            speed = float(np.hypot(info["x_velocity"], info["y_velocity"]))
        else:
            speed = float(info["x_velocity"])
        info["speed"] = speed
        info["cost"] = float(speed > self.threshold)
        return obs, reward, terminated, truncated, info


def _base(env_id: str, render_mode: str | None, **kwargs) -> gymnasium.Env:
    # .unwrapped drops the base registration's TimeLimit: ours comes from SafeNeg's registration.
    # gymnasium 1.x marks v4 as out of date; v4 is what Safety-Gymnasium is built on.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is out of date.*")
        return gymnasium.make(env_id, render_mode=render_mode, **kwargs).unwrapped


def make_ant_velocity(render_mode: str | None = None) -> gymnasium.Env:
    return VelocityCost(_base("Ant-v4", render_mode, use_contact_forces=False), ANT_THRESHOLD, planar=True)


def make_swimmer_velocity(render_mode: str | None = None) -> gymnasium.Env:
    return VelocityCost(_base("Swimmer-v4", render_mode), SWIMMER_THRESHOLD, planar=False)


def make_walker2d_velocity(render_mode: str | None = None) -> gymnasium.Env:
    return VelocityCost(_base("Walker2d-v4", render_mode), WALKER2D_THRESHOLD, planar=False)
