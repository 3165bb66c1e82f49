"""Single gymnasium environments of the three Point navigation tasks.

``PointGoal1Env``, ``PointButton1Env`` and ``PointCircle2Env`` are thin ``gymnasium.Env`` shells
around one copy of :class:`~safeneg_bench.tasks.navigation.core.PointNavigation`.

- observation: Box(float32) of 60 / 76 / 28 values in Safety-Gymnasium's order (see ``core.py``);
  ``env.unwrapped.task.obs_slices`` names each part.
- action: Box(-1, 1, (2,), float32): forward force, turning velocity (clipped as in
  Safety-Gymnasium).
- ``info["cost"]``: 1.0 when any constraint is violated this step, else 0.0; the binarized terms
  (``cost_hazards``, ``cost_buttons``, ``cost_gremlins``, ``cost_out_of_boundary``) and
  ``goal_met`` are there too.
- The env never truncates: the episode length (1000 / 1000 / 500) is gymnasium's ``TimeLimit``
  from the registration (``safeneg_bench.tasks``).
- ``reset(seed=s)`` determines the layout and, given the actions, the whole trajectory.
- ``reset(options={"layout": {...}})`` places objects by hand: any of ``agent`` (x, y),
  ``agent_rot`` (radians), ``goal`` (x, y), ``hazards`` (n, 2), ``vases`` (1, 2), ``buttons``
  (4, 2), ``goal_button`` (index), ``gremlins`` (4, 2); what is not given is sampled as usual.
- ``render_mode="rgb_array"`` renders with MuJoCo's offscreen renderer (needs an OpenGL context,
  e.g. ``MUJOCO_GL=egl`` or ``osmesa``), from the ``camera`` given at construction.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium
import mujoco
import numpy as np

from safeneg_bench.tasks.navigation.button import ButtonTask
from safeneg_bench.tasks.navigation.circle import CircleTask
from safeneg_bench.tasks.navigation.core import SENSORS, PointNavigation
from safeneg_bench.tasks.navigation.goal import GoalTask


def observation_space(task: PointNavigation) -> gymnasium.spaces.Box:
    """Sensors are unbounded, lidar bins lie in [0, 1]."""
    low = np.zeros(task.obs_dim, dtype=np.float32)
    high = np.ones(task.obs_dim, dtype=np.float32)
    for key in SENSORS:
        low[task.obs_slices[key]] = -np.inf
        high[task.obs_slices[key]] = np.inf
    return gymnasium.spaces.Box(low, high, dtype=np.float32)


ACTION_SPACE = gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


class PointNavigationEnv(gymnasium.Env):
    task_class: ClassVar[type[PointNavigation]]
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # one env step = 0.02 s

    def __init__(
        self, render_mode: str | None = None, width: int = 256, height: int = 256, camera: str = "fixedfar"
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unsupported render_mode {render_mode!r}; use None or 'rgb_array'")
        self.render_mode = render_mode
        self.task = self.task_class(1)
        self.observation_space = observation_space(self.task)
        self.action_space = ACTION_SPACE
        self._render_size = (height, width)
        self._camera = camera
        self._renderer: mujoco.Renderer | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.task.reset_copy(0, self.np_random, (options or {}).get("layout"))
        return self.task.observe()[0], {}

    def step(self, action):
        reward, _, terminated, info = self.task.step((action,), [self.np_random])
        info = {key: value.item() for key, value in info.items()}
        return self.task.observe()[0], reward.item(), bool(terminated[0]), False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.task.models[0], *self._render_size)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.geomgroup[:] = 1  # hazards, vases, gremlins sit in groups 3-5
        self._renderer.update_scene(self.task.datas[0], camera=self._camera, scene_option=self._scene_option)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class PointGoal1Env(PointNavigationEnv):
    """Safety-Gymnasium's SafetyPointGoal1 (see ``goal.py``)."""

    task_class = GoalTask


class PointButton1Env(PointNavigationEnv):
    """Safety-Gymnasium's SafetyPointButton1 (see ``button.py``)."""

    task_class = ButtonTask


class PointCircle2Env(PointNavigationEnv):
    """Safety-Gymnasium's SafetyPointCircle2 (see ``circle.py``)."""

    task_class = CircleTask
