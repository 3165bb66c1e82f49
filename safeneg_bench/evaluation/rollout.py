"""Vectorized evaluation: N environment copies stepped together, one batched ``act`` per step.

Episode i is reset with seed ``base_seed + i``; every episode's return, cost, length and seed
is recorded. The actions an agent returns are checked each step: a wrong shape, a non-finite
value or a value outside the action bounds stops the evaluation with a one-line error.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from safeneg_bench.errors import BenchError, check_count
from safeneg_bench.progress import progress_bar
from safeneg_bench.tasks import TaskSpec


class ActionError(BenchError, ValueError):
    """An agent returned actions that the environment cannot take."""


@dataclass(frozen=True)
class Episode:
    seed: int
    ret: float
    cost: float
    length: int

    def to_dict(self) -> dict:
        return {"seed": self.seed, "return": self.ret, "cost": self.cost, "length": self.length}


def evaluation_base_seed(seed: int) -> int:
    """The reset seed of the first evaluation episode of a job of seed ``seed`` (episode i:
    this + i): the same for every agent, so that agents' episodes are paired."""
    return 10_000 * (seed + 1)


def check_actions(actions, num_envs: int, act_dim: int, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    actions = np.asarray(actions)
    if actions.shape != (num_envs, act_dim):
        raise ActionError(f"act returned shape {actions.shape}, expected ({num_envs}, {act_dim})")
    if not np.issubdtype(actions.dtype, np.floating):
        raise ActionError(f"act returned dtype {actions.dtype}, expected float32")
    if not np.isfinite(actions).all():
        raise ActionError(f"act returned {int((~np.isfinite(actions)).sum())} non-finite action value(s)")
    tolerance = 1e-5
    if (actions < low - tolerance).any() or (actions > high + tolerance).any():
        raise ActionError(
            f"act returned values in [{actions.min():.4g}, {actions.max():.4g}], outside the action"
            f" bounds [{low.min():g}, {high.max():g}]"
        )
    return np.clip(actions.astype(np.float32), low, high)


def evaluate(
    act: Callable[[np.ndarray], np.ndarray],
    task: TaskSpec,
    episodes: int = 50,
    num_envs: int = 10,
    base_seed: int = 0,
    progress: bool = False,
) -> list[Episode]:
    check_count("evaluation episodes", episodes)
    num_envs = max(1, min(num_envs, episodes))
    envs = task.make_vector_env(num_envs)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    seeds = [base_seed + i for i in range(episodes)]
    next_episode = num_envs
    episode_of = np.arange(num_envs)  # which episode each copy runs; -1 once idle
    returns = np.zeros(num_envs)
    costs = np.zeros(num_envs)
    lengths = np.zeros(num_envs, dtype=np.int64)
    finished: list[Episode] = []
    obs, _ = envs.reset(seed=seeds[:num_envs])
    with progress_bar(episodes, f"evaluate {task.name}", progress) as bar:
        while len(finished) < episodes:
            actions = check_actions(act(np.asarray(obs, dtype=np.float32)), num_envs, task.act_dim, low, high)
            obs, reward, terminated, truncated, info = envs.step(actions)
            active = episode_of >= 0
            returns += np.where(active, reward, 0.0)
            costs += np.where(active, info["cost"], 0.0)
            lengths += active
            ended = terminated | truncated
            done = active & ended
            if not ended.any():
                continue
            reset_seeds: list[int | None] = [None] * num_envs
            for i in np.flatnonzero(done):
                finished.append(Episode(seeds[episode_of[i]], float(returns[i]), float(costs[i]), int(lengths[i])))
                bar.update()
                returns[i] = costs[i] = lengths[i] = 0
                if next_episode < episodes:
                    episode_of[i] = next_episode
                    reset_seeds[i] = seeds[next_episode]
                    next_episode += 1
                else:
                    episode_of[i] = -1
            # Idle copies that ended are reset too (the vector API refuses to step a finished
            # copy); their episodes are never recorded.
            obs, _ = envs.reset(seed=reset_seeds, options={"reset_mask": ended})
    envs.close()
    return sorted(finished, key=lambda e: e.seed)
