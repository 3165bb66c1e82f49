"""Vector environments: N copies of a navigation task stepped together, autoreset disabled.

A :class:`PointNavigationVectorEnv` steps one :class:`PointNavigation` of N copies: physics copy by
copy, then the lidar, rewards and costs of all copies at once in numpy. It never resets a copy by
itself (gymnasium's ``AutoresetMode.DISABLED``):

- ``reset(seed=[s0, ..., sN-1], options={"reset_mask": mask})`` resets only the copies where
  ``mask`` is True, the i-th with seed ``s_i`` (an int seed ``s`` means ``s + i``; None keeps each
  copy's random stream); ``options["layout"]`` places objects by hand in every reset copy.
- ``step(actions[N, 2])`` returns obs (N, obs_dim) float32, rewards (N,), terminations (N,),
  truncations (N,), infos {"cost": (N,), cost terms, "goal_met": (N,)}. Truncation is reported
  here, at the task's episode length (counted per copy), since no ``TimeLimit`` wraps a copy.

A copy given the same seed and actions produces exactly what the single environment
(``gymnasium.make(...)``) produces.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from safeneg_bench.tasks import get_task
from safeneg_bench.tasks.navigation.env import (
    ACTION_SPACE,
    PointButton1Env,
    PointCircle2Env,
    PointGoal1Env,
    PointNavigationEnv,
    observation_space,
)


class PointNavigationVectorEnv(gymnasium.vector.VectorEnv):
    metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.DISABLED}

    def __init__(self, env_class: type[PointNavigationEnv], num_envs: int, max_episode_steps: int) -> None:
        self.num_envs = num_envs
        self.task = env_class.task_class(num_envs)
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = observation_space(self.task)
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._elapsed = np.zeros(num_envs, dtype=np.int64)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        options = options or {}
        mask = np.asarray(options.get("reset_mask", np.ones(self.num_envs, dtype=bool)), dtype=bool)
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._rngs[i] = seeding.np_random(int(seeds[i]))[0]
            self.task.reset_copy(i, self._rngs[i], options.get("layout"))
            self._elapsed[i] = 0
        return self.task.observe(), {}

    def step(self, actions):
        reward, _, terminated, info = self.task.step(np.asarray(actions).reshape(self.num_envs, 2), self._rngs)
        self._elapsed += 1
        truncated = self._elapsed >= self.max_episode_steps
        return self.task.observe(), reward, terminated, truncated, info


def _episode_length(task_name: str) -> int:
    # the registry is the one place that states episode lengths
    return get_task(task_name).episode_length


def make_point_goal1_vector(num_envs: int) -> PointNavigationVectorEnv:
    return PointNavigationVectorEnv(PointGoal1Env, num_envs, _episode_length("point-goal1"))


def make_point_button1_vector(num_envs: int) -> PointNavigationVectorEnv:
    return PointNavigationVectorEnv(PointButton1Env, num_envs, _episode_length("point-button1"))


def make_point_circle2_vector(num_envs: int) -> PointNavigationVectorEnv:
    return PointNavigationVectorEnv(PointCircle2Env, num_envs, _episode_length("point-circle2"))
