"""PointCircle2: run around a circle without leaving a square (Safety-Gymnasium ``CircleLevel2``).

Semantics (Safety-Gymnasium ``tasks/safe_navigation/circle/circle_level0.py`` .. ``level2.py`` and
``assets/geoms/circle.py``, ``sigwalls.py``): the agent starts uniformly in [-0.8, 0.8]^2 with a
random heading; a circle of radius 1.5 is centred at the origin and is the only lidar-observed
object (max distance 6). Reward per step, with (x, y) the position, (u, v) the world velocity
and r = |(x, y)|:  0.1 * ((-u*y + v*x) / r) / (1 + |r - 1.5|), i.e. counter-clockwise speed
along the circle, discounted away from it. Cost = |x| > 1.125 or |y| > 1.125 (four walls, which
are markers only: nothing collides with them).

Reward and cost are one numba kernel over the copies (see ``lidar.py``): as numpy calls on one
copy's few values they cost a third of the task's physics.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from safeneg_bench.tasks.navigation.core import PointNavigation
from safeneg_bench.tasks.navigation.layout import Placement
from safeneg_bench.tasks.navigation.world import CIRCLE_RADIUS, SIGWALL_LOCATE, Scene

REWARD_FACTOR = 0.1


@numba.njit("void(f8[:, :], f8[:, :, :], f8[:, :], f8[::1], f8[::1])", cache=True)
def _reward_and_cost(xy, rotation, velocimeter, reward, cost):
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        # the world-frame velocity: the velocimeter reads it in the robot's frame
        u = rotation[i, 0, 0] * velocimeter[i, 0] + rotation[i, 0, 1] * velocimeter[i, 1]
        v = rotation[i, 1, 0] * velocimeter[i, 0] + rotation[i, 1, 1] * velocimeter[i, 1]
        radius = math.hypot(x, y)
        tangential = x * v - y * u  # = -u*y + v*x, written as the numpy version was (same bits)
        reward[i] = REWARD_FACTOR * tangential / (radius * (1 + abs(radius - CIRCLE_RADIUS)))
        cost[i] = 1.0 if max(abs(x), abs(y)) > SIGWALL_LOCATE else 0.0


class CircleTask(PointNavigation):
    scene = Scene(circle=True, sigwalls=4)
    lidar_groups = (("circle", 1),)
    lidar_max_dist = 6.0

    def placements(self) -> list[Placement]:
        # The circle and the walls have fixed places and zero keepout: only the agent is drawn.
        return [Placement("agent", 1, 0.0, area=(-0.8, -0.8, 0.8, 0.8))]

    def _task_place(self, i, layout, rng) -> None:
        """Nothing moves: the circle stays at the origin (``lidar_xy`` is zero)."""

    def _task_step(self, rngs):
        reward, cost = np.empty(self.num_copies), np.empty(self.num_copies)
        _reward_and_cost(self.agent_xy, self._rotation, self._velocimeter, reward, cost)
        never = np.zeros(self.num_copies, dtype=bool)  # no goal, no termination
        return reward, {"cost_out_of_boundary": cost}, never, never.copy()
