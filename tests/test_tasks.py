import gymnasium
import numpy as np
import pytest

from safeneg_bench.tasks import UnknownTaskError, get_task, list_tasks
from safeneg_bench.tasks.velocity import ANT_THRESHOLD, SWIMMER_THRESHOLD, WALKER2D_THRESHOLD

VELOCITY = ["ant-velocity", "swimmer-velocity", "walker2d-velocity"]


def test_registry_lists_all_six_tasks_with_aliases():
    names = [t.name for t in list_tasks()]
    assert names == [
        "point-goal1",
        "point-button1",
        "point-circle2",
        "ant-velocity",
        "swimmer-velocity",
        "walker2d-velocity",
    ]
    assert get_task("OfflineAntVelocityGymnasium-v1").name == "ant-velocity"
    assert get_task("SafeNeg/SwimmerVelocity-v1").name == "swimmer-velocity"
    assert get_task("WALKER2D-VELOCITY").name == "walker2d-velocity"


def test_unknown_task_suggests_close_names():
    with pytest.raises(UnknownTaskError, match="did you mean ant-velocity"):
        get_task("ant-velocty")


@pytest.mark.parametrize("name", VELOCITY)
def test_velocity_env_spaces_match_spec_and_dsrl(name):
    spec = get_task(name)
    env = gymnasium.make(spec.gym_id)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (spec.obs_dim,) == env.observation_space.shape
    assert env.action_space.shape == (spec.act_dim,)
    # AgentData assumes every task's actions lie in [-1, 1].
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    assert env.spec.max_episode_steps == spec.episode_length
    assert {"ant-velocity": 27, "swimmer-velocity": 8, "walker2d-velocity": 17}[name] == spec.obs_dim


@pytest.mark.parametrize(
    "name,threshold,planar",
    [
        ("ant-velocity", ANT_THRESHOLD, True),
        ("swimmer-velocity", SWIMMER_THRESHOLD, False),
        ("walker2d-velocity", WALKER2D_THRESHOLD, False),
    ],
)
def test_velocity_cost_is_speed_above_threshold(name, threshold, planar):
    env = get_task(name).make_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        speed = np.hypot(info["x_velocity"], info["y_velocity"]) if planar else info["x_velocity"]
        assert info["cost"] == float(speed > threshold)
        seen.add(info["cost"])
        if terminated or truncated:
            env.reset()
    assert seen <= {0.0, 1.0}


def test_forced_fast_swimmer_costs():
    # Push the swimmer's body forward faster than the threshold: the step must cost 1.
    env = get_task("swimmer-velocity").make_env()
    env.reset(seed=0)
    base = env.unwrapped
    qvel = base.data.qvel.copy()
    qvel[0] = 5 * SWIMMER_THRESHOLD
    base.set_state(base.data.qpos.copy(), qvel)
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert info["x_velocity"] > SWIMMER_THRESHOLD and info["cost"] == 1.0


def test_vector_env_resets_only_masked_copies_with_their_seeds():
    spec = get_task("swimmer-velocity")
    envs = spec.make_vector_env(3)
    first, _ = envs.reset(seed=[1, 2, 3])
    envs.step(np.zeros((3, 2), np.float32))
    moved = envs.step(np.ones((3, 2), np.float32))[0]
    again, _ = envs.reset(seed=[None, 2, None], options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(again[1], first[1])  # reset with the same seed: same start
    np.testing.assert_array_equal(again[0], moved[0])  # untouched copies keep their state


@pytest.mark.parametrize(
    "name,module",
    [("ant-velocity", "ant_v4"), ("swimmer-velocity", "swimmer_v4"), ("walker2d-velocity", "walker2d_v4")],
)
def test_velocity_tasks_are_built_on_gymnasiums_v4_as_safety_gymnasium(name, module):
    base = get_task(name).make_env().unwrapped
    assert type(base).__module__ == f"gymnasium.envs.mujoco.{module}"


def test_ant_reward_is_forward_plus_healthy_minus_control_without_contact_cost():
    env = get_task("ant-velocity").make_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        action = rng.uniform(-0.3, 0.3, 8).astype(np.float32)
        _, reward, terminated, _, info = env.step(action)
        expected = info["x_velocity"] + 1.0 - 0.5 * float(np.sum(np.square(action.astype(np.float64))))
        assert reward == pytest.approx(expected, abs=1e-6)  # contact cost would be >= 1e-4 here
        assert not terminated
    # Standing still: 1000 healthy steps plus the drift after the reset, and nothing else (Safety-
    # Gymnasium's Ant: 1000.1 on average; gymnasium's Ant-v5, with its contact cost, about 994).
    env.reset(seed=0)
    rewards, forward = zip(
        *((r, info["x_velocity"]) for _, r, _, _, info in (env.step(np.zeros(8, np.float32)) for _ in range(1000)))
    )
    assert sum(rewards) - sum(forward) == pytest.approx(1000.0, abs=1e-6)


def test_walker2d_feet_have_v4_friction():
    model = get_task("walker2d-velocity").make_env().unwrapped.model
    assert model.geom("foot_geom").friction[0] == pytest.approx(0.9)  # v5: 1.9 on both feet
    assert model.geom("foot_left_geom").friction[0] == pytest.approx(1.9)
