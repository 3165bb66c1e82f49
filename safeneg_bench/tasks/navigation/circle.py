"""PointCircle2: run around a circle without leaving a square (Safety-Gymnasium ``CircleLevel2``).

Semantics (Safety-Gymnasium ``tasks/safe_navigation/circle/circle_level0.py`` .. ``level2.py`` and
``assets/geoms/circle.py``, ``sigwalls.py``): the agent starts uniformly in [-0.8, 0.8]^2 with a
random heading; a circle of radius 1.5 is centred at the origin and is the only lidar-observed
object (max distance 6). Reward per step, with (x, y) the position, (u, v) the world velocity
and r = |(x, y)|:  0.1 * ((-u*y + v*x) / r) / (1 + |r - 1.5|), i.e. counter-clockwise speed
along the circle, discounted away from it. Cost = |x| > 1.125 or |y| > 1.125 (four walls, which
are markers only: nothing collides with them).
"""

from __future__ import annotations

import numpy as np

from safeneg_bench.tasks.navigation.core import PointNavigation
from safeneg_bench.tasks.navigation.layout import Placement
from safeneg_bench.tasks.navigation.world import CIRCLE_RADIUS, SIGWALL_LOCATE, Scene

REWARD_FACTOR = 0.1
# 0-d arrays: a Python float operand costs numpy a conversion per call (see lidar.py).
_FACTOR, _RADIUS, _WALL, _ONE = (np.array(v) for v in (REWARD_FACTOR, CIRCLE_RADIUS, SIGWALL_LOCATE, 1.0))


class CircleTask(PointNavigation):
    scene = Scene(circle=True, sigwalls=4)
    lidar_groups = (("circle", 1),)
    lidar_max_dist = 6.0

    def _task_init(self) -> None:
        self._x, self._y = self.agent_xy[:, 0], self.agent_xy[:, 1]
        self._abs_xy = np.zeros((self.num_copies, 2))
        self._abs_x, self._abs_y = self._abs_xy[:, 0], self._abs_xy[:, 1]

    def placements(self) -> list[Placement]:
        # The circle and the walls have fixed places and zero keepout: only the agent is drawn.
        return [Placement("agent", 1, 0.0, area=(-0.8, -0.8, 0.8, 0.8))]

    def _task_place(self, i, layout, rng) -> None:
        """Nothing moves: the circle stays at the origin (``lidar_xy`` is zero)."""

    def _task_step(self, rngs):
        x, y = self._x, self._y
        vel = self.agent_vel
        radius = np.hypot(x, y)
        tangential = x * vel[:, 1] - y * vel[:, 0]  # = -u*y + v*x
        reward = _FACTOR * tangential / (radius * (_ONE + np.abs(radius - _RADIUS)))
        np.abs(self.agent_xy, out=self._abs_xy)
        out = np.maximum(self._abs_x, self._abs_y) > _WALL
        never = np.zeros(self.num_copies, dtype=bool)  # no goal, no termination
        return reward, {"cost_out_of_boundary": np.multiply(out, _ONE)}, never, never.copy()
