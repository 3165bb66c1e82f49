"""The observation-only navigation behaviour (``lidar`` source): it reads the observation and
nothing else, its knobs move cost and return, and its pools are the same whatever the copies."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from safeneg_bench.data.behaviour.lidar import LidarController, LidarNavigationSource
from safeneg_bench.data.pool import PoolError
from safeneg_bench.data.sources import record_episodes
from safeneg_bench.tasks import get_task


def _episode(name: str, seed: int, **knobs) -> tuple[float, float]:
    env = gymnasium.make(get_task(name).gym_id)
    layout = env.unwrapped.task
    controller = LidarController(name, layout.obs_slices, max_dist=layout.lidar_max_dist, **knobs)
    obs, _ = env.reset(seed=seed)
    total_reward = total_cost = 0.0
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(controller.act(obs))
        total_reward += reward
        total_cost += info["cost"]
        done = terminated or truncated
    return total_reward, total_cost


def test_action_is_a_function_of_the_observation_alone():
    env = gymnasium.make("SafeNeg/PointButton1-v0")
    layout = env.unwrapped.task
    controller = LidarController("point-button1", layout.obs_slices, max_dist=layout.lidar_max_dist)
    observations = []
    obs, _ = env.reset(seed=3)
    for _ in range(50):
        observations.append(obs)
        obs, *_ = env.step(controller.act(obs))
    batch = np.stack(observations)
    actions = controller.act(batch)
    assert actions.shape == (50, 2) and actions.dtype == np.float32
    assert np.array_equal(actions[7], controller.act(batch[7]))  # one row or many: the same
    assert np.all(np.abs(actions) <= 1.0)


def test_goal_decoded_from_the_lidar_is_where_the_goal_is():
    env = gymnasium.make("SafeNeg/PointGoal1-v0")
    task = env.unwrapped.task
    controller = LidarController("point-goal1", task.obs_slices, max_dist=task.lidar_max_dist)
    obs, _ = env.reset(seed=0, options={"layout": {"agent": (0.0, 0.0), "agent_rot": 0.5, "goal": (1.0, 0.7)}})
    goal, seen = controller._decode(obs[None, task.obs_slices["goal_lidar"]])
    offset = task.goal_xy[0] - task.agent_xy[0]
    heading = task.agent_heading[0]
    in_robot_frame = [
        offset[0] * np.cos(heading) + offset[1] * np.sin(heading),
        -offset[0] * np.sin(heading) + offset[1] * np.cos(heading),
    ]
    assert seen[0]
    np.testing.assert_allclose(goal[0], in_robot_frame, atol=0.02)


@pytest.mark.parametrize("name", ["point-goal1", "point-button1"])
def test_cautious_controller_is_safe_and_reaches_goals_reckless_one_costs_more(name):
    # A random policy earns about 0 (test_navigation_envs); a cautious robot stalls in a few
    # layouts (between two obstacles), hence several episodes.
    cautious = np.array([_episode(name, seed, risk=0.0) for seed in range(6)])
    reckless = np.array([_episode(name, seed, risk=1.0) for seed in range(6)])
    assert cautious[:, 0].mean() > 5.0
    assert cautious[:, 1].mean() < 15.0
    assert reckless[:, 1].mean() > cautious[:, 1].mean() + 20.0


def test_pool_is_the_same_whatever_the_number_of_copies():
    task = get_task("point-goal1")
    one = record_episodes(task, LidarNavigationSource(), 2, seed=0, num_envs=1)
    two = record_episodes(task, LidarNavigationSource(), 2, seed=0, num_envs=2)
    assert one.content_hash == two.content_hash


def test_source_refuses_other_tasks():
    with pytest.raises(PoolError, match="only serves point-goal1, point-button1"):
        LidarNavigationSource().policy(get_task("point-circle2"), np.random.default_rng(0))
