"""Safety-Gymnasium's Point navigation tasks (Goal1, Button1, Circle2), native on mujoco.

Modules: ``world`` (MJCF), ``layout`` (placements with keepouts), ``lidar`` (pseudo-lidar),
``core`` (N copies: physics, observation), ``goal`` / ``button`` / ``circle`` (task semantics),
``env`` (single gymnasium envs), ``vector`` (vector envs), ``controllers`` (scripted policies).
See docs/navigation.md.
"""

from safeneg_bench.tasks.navigation.env import PointButton1Env, PointCircle2Env, PointGoal1Env
from safeneg_bench.tasks.navigation.vector import (
    make_point_button1_vector,
    make_point_circle2_vector,
    make_point_goal1_vector,
)

__all__ = [
    "PointGoal1Env",
    "PointButton1Env",
    "PointCircle2Env",
    "make_point_goal1_vector",
    "make_point_button1_vector",
    "make_point_circle2_vector",
]
