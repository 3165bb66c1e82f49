"""Registration, seeding, the vector envs, rendering and the scripted controllers."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safeneg_bench.tasks  # noqa: F401  (registers the SafeNeg/* ids)
from safeneg_bench.data.behaviour.scripted import ButtonController, CircleController, GoalController
from safeneg_bench.tasks import get_task
from safeneg_bench.tasks.navigation import (
    PointButton1Env,
    PointCircle2Env,
    PointGoal1Env,
    make_point_button1_vector,
    make_point_circle2_vector,
    make_point_goal1_vector,
)

TASKS = {
    "point-goal1": (PointGoal1Env, make_point_goal1_vector, GoalController),
    "point-button1": (PointButton1Env, make_point_button1_vector, ButtonController),
    "point-circle2": (PointCircle2Env, make_point_circle2_vector, CircleController),
}


def random_actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 2)).astype(np.float32)


@pytest.mark.parametrize("name", TASKS)
def test_gymnasium_make_and_check_env(name):
    spec = get_task(name)
    env = gymnasium.make(spec.gym_id)
    assert env.spec.max_episode_steps == spec.episode_length
    assert env.observation_space.shape == (spec.obs_dim,)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and info["cost"] in (0.0, 1.0)
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("name", TASKS)
def test_same_seed_same_layout_and_trajectory(name):
    env_class = TASKS[name][0]
    runs = []
    for _ in range(2):
        env = env_class()
        obs, _ = env.reset(seed=7)
        trajectory = [obs] + [env.step(a)[0] for a in random_actions(60)]
        runs.append((env.task.lidar_xy.copy(), np.array(trajectory)))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    other = env_class()
    other.reset(seed=8)
    assert not np.allclose(other.task.agent_xy, env.task.agent_xy)


def test_time_limit_from_registration():
    env = gymnasium.make("SafeNeg/PointCircle2-v0")
    env.reset(seed=0)
    truncated = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(500)]
    assert truncated[-1] and not any(truncated[:-1])


@pytest.mark.parametrize("name", TASKS)
def test_vector_env_equals_single_envs(name):
    env_class, make_vector, _ = TASKS[name]
    spec = get_task(name)
    seeds = [3, 4, 5]
    venv = make_vector(3)
    assert isinstance(venv, gymnasium.vector.VectorEnv)
    singles = [gymnasium.make(spec.gym_id) for _ in seeds]
    vobs, _ = venv.reset(seed=seeds)
    for env, seed, o in zip(singles, seeds, vobs):
        np.testing.assert_array_equal(env.reset(seed=seed)[0], o)
    actions = np.stack([random_actions(120, seed) for seed in seeds], axis=1)
    for t, step_actions in enumerate(actions):
        if t == 60:  # reset only copy 1, with a fresh seed; the others go on
            mask = np.array([False, True, False])
            vobs, _ = venv.reset(seed=[None, 11, None], options={"reset_mask": mask})
            np.testing.assert_array_equal(singles[1].reset(seed=11)[0], vobs[1])
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(step_actions)
        assert vinfo["cost"].shape == (3,)
        for i, env in enumerate(singles):
            obs, reward, terminated, truncated, info = env.step(step_actions[i])
            np.testing.assert_array_equal(obs, vobs[i])
            assert reward == vrew[i] and terminated == vterm[i] and truncated == vtrunc[i]
            for key, value in info.items():
                assert value == vinfo[key][i], key


def test_vector_env_truncates_itself_and_never_resets():
    venv = make_point_circle2_vector(2)
    venv.reset(seed=[0, 1])
    for t in range(1, 503):
        obs, _, _, truncated, _ = venv.step(np.zeros((2, 2), dtype=np.float32))
        assert truncated.all() == (t >= 500)
    # still the same episode: no automatic reset happened (the agent stayed where it stopped)
    assert venv._elapsed.tolist() == [502, 502]


def test_render_rgb_array_or_skip():
    env = PointGoal1Env(render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as error:  # no OpenGL context here (set MUJOCO_GL=egl or osmesa)
        pytest.skip(f"offscreen rendering unavailable: {error}")
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def run_episode(env, act, seed):
    env.reset(seed=seed)
    total_reward = total_cost = 0.0
    done = False
    while not done:
        _, reward, terminated, truncated, info = env.step(act())
        total_reward += reward
        total_cost += info["cost"]
        done = terminated or truncated
    return total_reward, total_cost


@pytest.mark.parametrize("name, floor", [("point-goal1", 10.0), ("point-button1", 5.0), ("point-circle2", 25.0)])
def test_random_policy_earns_nothing_controller_clearly_more(name, floor):
    env = gymnasium.make(get_task(name).gym_id)
    env.action_space.seed(0)
    random_return, _ = run_episode(env, env.action_space.sample, seed=0)
    controller = TASKS[name][2](risk=0.0, speed=1.0, noise=0.0, seed=0)
    scripted_return, _ = run_episode(env, lambda: controller.act(env), seed=0)
    assert abs(random_return) < 3.0
    assert scripted_return > floor > random_return + 2.0


def test_controller_knobs_move_cost_and_return():
    env = gymnasium.make("SafeNeg/PointCircle2-v0")
    safe = run_episode(env, (lambda c: lambda: c.act(env))(CircleController(risk=0.0)), seed=1)
    risky = run_episode(env, (lambda c: lambda: c.act(env))(CircleController(risk=1.0)), seed=1)
    slow = run_episode(env, (lambda c: lambda: c.act(env))(CircleController(risk=0.0, speed=0.3)), seed=1)
    assert risky[1] > safe[1] + 100 and risky[0] > safe[0]
    assert slow[0] < safe[0]
