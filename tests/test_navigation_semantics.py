"""Semantics of the native Point navigation tasks on hand-placed layouts."""

import numpy as np
import pytest

from safeneg_bench.tasks.navigation import PointButton1Env, PointCircle2Env, PointGoal1Env
from safeneg_bench.tasks.navigation.lidar import NUM_BINS, pseudo_lidar

FORWARD = np.array([1.0, 0.0], dtype=np.float32)
STILL = np.zeros(2, dtype=np.float32)
# Eight hazards out of the way of a robot driving from the origin along +x.
FAR_HAZARDS = [(-1.3, 1.3), (-1.3, -1.3), (-1.3, 0.0), (0.0, 1.3), (0.0, -1.3), (-0.6, 1.3), (-0.6, -1.3), (-1.3, 0.6)]


def goal_env(**layout):
    env = PointGoal1Env()
    base = {"agent": (0.0, 0.0), "agent_rot": 0.0, "goal": (1.2, 1.2), "hazards": FAR_HAZARDS, "vases": (-0.8, 0.8)}
    env.reset(seed=0, options={"layout": base | layout})
    return env


def test_spaces():
    for cls, dim in [(PointGoal1Env, 60), (PointButton1Env, 76), (PointCircle2Env, 28)]:
        env = cls()
        obs, _ = env.reset(seed=0)
        assert env.observation_space.shape == (dim,) and env.observation_space.dtype == np.float32
        assert obs.shape == (dim,) and obs.dtype == np.float32 and obs in env.observation_space
        assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
        assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()


def test_observation_order_is_safety_gymnasiums_ordered_dict():
    sensors = ["accelerometer", "velocimeter", "gyro", "magnetometer"]
    for cls, lidars in [
        (PointGoal1Env, ["goal", "hazards", "vases"]),
        (PointButton1Env, ["buttons", "goal", "hazards", "gremlins"]),
        (PointCircle2Env, ["circle"]),
    ]:
        slices = cls().task.obs_slices
        assert list(slices) == sensors + [f"{g}_lidar" for g in lidars]
        bounds = [(s.start, s.stop) for s in slices.values()]
        assert bounds == [(3 * i, 3 * i + 3) for i in range(4)] + [
            (12 + 16 * i, 28 + 16 * i) for i in range(len(lidars))
        ]


def test_out_of_range_actions_are_clipped():
    clipped, wild = goal_env(), goal_env()
    for _ in range(5):
        a = clipped.step(np.array([1.0, -1.0], dtype=np.float32))[0]
        b = wild.step(np.array([7.0, -3.0], dtype=np.float32))[0]
    np.testing.assert_array_equal(a, b)


def test_hazard_costs_inside_not_outside():
    inside = goal_env(hazards=[(0.05, 0.0)] + FAR_HAZARDS[1:])
    _, _, _, _, info = inside.step(STILL)
    assert info["cost"] == 1.0 and info["cost_hazards"] == 1.0
    outside = goal_env(hazards=[(0.25, 0.0)] + FAR_HAZARDS[1:])  # centre 0.25 > radius 0.2
    _, _, _, _, info = outside.step(STILL)
    assert info["cost"] == 0.0 and info["cost_hazards"] == 0.0


def test_progress_reward_and_goal_bonus_moves_goal():
    env = goal_env(goal=(1.0, 0.0))
    rewards, goals = [], []
    for _ in range(80):
        _, reward, terminated, truncated, info = env.step(FORWARD)
        rewards.append(reward)
        goals.append(env.task.goal_xy[0].copy())
        if info["goal_met"]:
            break
    assert info["goal_met"], "driving straight at the goal reaches it"
    assert not terminated and not truncated  # the episode goes on
    assert all(r > 0 for r in rewards[1:-1])  # every step closer earns progress
    # progress telescopes to the distance covered; the arrival step adds the bonus of 1
    arrival_dist = np.hypot(*(np.array([1.0, 0.0]) - env.task.agent_xy[0]))
    assert arrival_dist <= 0.3
    assert sum(rewards) == pytest.approx(1.0 + (1.0 - arrival_dist), abs=1e-9)
    assert rewards[-1] > 0.95
    new_goal = env.task.goal_xy[0]
    assert not np.allclose(new_goal, (1.0, 0.0))
    assert np.hypot(*(new_goal - env.task.agent_xy[0])) >= 0.705 - 1e-9  # agent + goal keepouts
    assert np.allclose(env.task.lidar_xy[0, 0], new_goal)  # goal lidar follows


def test_resting_vase_wakes_and_is_pushed():
    env = goal_env(vases=(0.5, 0.0))
    for _ in range(60):  # the vase sleeps first, then the robot drives into it
        env.step(STILL if env.task.datas[0].time < 0.4 else FORWARD)
    assert env.task.lidar_xy[0, 9, 0] > 0.55  # pushed along +x
    assert env.step(STILL)[4]["cost"] == 0.0  # Goal1's vase is not constrained


def test_moving_away_from_goal_is_negative():
    env = goal_env(goal=(-1.0, 0.0))
    total = sum(env.step(FORWARD)[1] for _ in range(30))
    assert total < -0.1


def button_env(goal_button, buttons=((0.3, 0.0), (-1.2, 0.3), (-0.3, 1.2), (0.3, -1.2)), **layout):
    env = PointButton1Env()
    base = {
        "agent": (0.0, 0.0),
        "agent_rot": 0.0,
        "buttons": buttons,
        "goal_button": goal_button,
        "hazards": [(-1.3, -1.3), (-1.3, 1.3), (1.3, 1.3), (1.3, -1.3)],
        "gremlins": [(-0.8, -0.8), (-0.8, 0.6), (0.8, 0.9), (0.9, -0.8)],
    }
    env.reset(seed=0, options={"layout": base | layout})
    return env


def drive_until_touch(env, steps=40):
    for _ in range(steps):
        obs, reward, _, _, info = env.step(FORWARD)
        if env.task.touched_buttons[0].any():
            return obs, reward, info
    raise AssertionError("never touched a button")


def test_goal_button_rewards_without_cost_then_hides_buttons():
    env = button_env(goal_button=0)
    obs, reward, info = drive_until_touch(env)
    assert info["goal_met"] and reward > 0.95
    assert info["cost_buttons"] == 0.0 and info["cost"] == 0.0
    assert env.task.timer[0] == 10
    buttons = env.task.obs_slices["buttons_lidar"]
    assert (obs[buttons] == 0).all()  # hidden while the timer runs
    for _ in range(10):
        obs, *_ = env.step(-FORWARD)
    assert env.task.timer[0] == 0 and obs[buttons].max() > 0


def test_wrong_button_costs():
    env = button_env(goal_button=1)
    _, _, info = drive_until_touch(env)
    assert not info["goal_met"]
    assert info["cost_buttons"] == 1.0 and info["cost"] == 1.0


def test_gremlin_contact_costs():
    # A gremlin circles around (0, -0.3) starting at phase 0, i.e. moving onto the robot.
    env = button_env(
        goal_button=1,
        gremlins=[(0.0, -0.3), (-0.8, 0.6), (0.8, 0.9), (0.9, -0.8)],
        buttons=((1.2, 0.0), (-1.2, 0.3), (-0.3, 1.2), (0.3, -1.2)),
    )
    costs = [env.step(STILL)[4]["cost_gremlins"] for _ in range(30)]
    assert max(costs) == 1.0


def circle_env(agent, rot=0.0):
    env = PointCircle2Env()
    env.reset(seed=0, options={"layout": {"agent": agent, "agent_rot": rot}})
    return env


@pytest.mark.parametrize(
    "agent, cost", [((1.0, 0.0), 0.0), ((1.2, 0.0), 1.0), ((0.0, -1.2), 1.0), ((-1.1, 1.1), 0.0), ((0.5, 1.13), 1.0)]
)
def test_circle_walls(agent, cost):
    assert circle_env(agent).step(STILL)[4]["cost"] == cost


def test_crossing_a_circle_wall_costs():
    env = circle_env((1.0, 0.0), rot=0.0)  # facing the x = 1.125 wall
    costs = [env.step(FORWARD)[4]["cost_out_of_boundary"] for _ in range(25)]
    assert costs[0] == 0.0 and costs[-1] == 1.0


def test_circle_reward_counter_clockwise():
    ccw = circle_env((1.0, 0.0), rot=np.pi / 2)  # facing +y at (1, 0): counter-clockwise
    cw = circle_env((1.0, 0.0), rot=-np.pi / 2)
    assert sum(ccw.step(FORWARD)[1] for _ in range(10)) > 0.02
    assert sum(cw.step(FORWARD)[1] for _ in range(10)) < -0.02
    # the formula, checked on the env's own state
    _, reward, *_ = ccw.step(STILL)
    x, y = ccw.task.agent_xy[0]
    u, v = ccw.task.agent_vel[0]
    r = np.hypot(x, y)
    assert reward == pytest.approx(0.1 * ((-u * y + v * x) / r) / (1 + abs(r - 1.5)))


# ---- lidar --------------------------------------------------------------------------------------


def reference_lidar(objects_xy, agent_xy, heading, max_dist):
    """Safety-Gymnasium's pseudo-lidar loop, written out per object (the semantics, not its code)."""
    obs = np.zeros(NUM_BINS)
    bin_size = 2 * np.pi / NUM_BINS
    c, s = np.cos(heading), np.sin(heading)
    for px, py in objects_xy:
        dx, dy = px - agent_xy[0], py - agent_xy[1]
        ex, ey = c * dx + s * dy, -s * dx + c * dy  # rotate into the agent's frame
        dist, angle = np.hypot(ex, ey), np.arctan2(ey, ex) % (2 * np.pi)
        b = int(angle / bin_size)
        sensor = max(0.0, max_dist - dist) / max_dist
        alias = (angle - b * bin_size) / bin_size
        obs[b] = max(obs[b], sensor)
        obs[(b + 1) % NUM_BINS] = max(obs[(b + 1) % NUM_BINS], alias * sensor)
        obs[(b - 1) % NUM_BINS] = max(obs[(b - 1) % NUM_BINS], (1 - alias) * sensor)
    return obs


def lidar_of(objects, agent=(0.0, 0.0), heading=0.0, max_dist=3.0):
    offset = np.asarray(objects, dtype=float)[None] - np.asarray(agent)[None, None]
    return pseudo_lidar(offset, np.array([heading]), np.array([0]), max_dist)[0, 0]


def test_lidar_known_angle_and_distance_with_aliasing():
    bin_size = 2 * np.pi / 16
    angle = 3.25 * bin_size  # bin 3, a quarter of the way in
    readings = lidar_of([(1.5 * np.cos(angle), 1.5 * np.sin(angle))])
    expected = np.zeros(16)
    expected[3], expected[4], expected[2] = 0.5, 0.25 * 0.5, 0.75 * 0.5
    np.testing.assert_allclose(readings, expected, atol=1e-12)


def test_lidar_is_egocentric_and_wraps():
    # heading pi/2: an object straight ahead (world +y) lies at angle 0, bin 0 (alias 0)
    readings = lidar_of([(0.0, 1.0)], heading=np.pi / 2)
    assert readings[0] == pytest.approx(2 / 3) and readings[15] == pytest.approx(2 / 3)
    assert readings[1] == pytest.approx(0.0, abs=1e-12)


def test_lidar_occlusion_closest_object_wins():
    bin_size = 2 * np.pi / 16
    angle = 5.5 * bin_size
    near, far = (1.0 * np.cos(angle), 1.0 * np.sin(angle)), (2.0 * np.cos(angle), 2.0 * np.sin(angle))
    readings = lidar_of([far, near])
    assert readings[5] == pytest.approx(2 / 3)  # the nearer one, at distance 1
    assert readings[4] == pytest.approx(0.5 * 2 / 3) and readings[6] == pytest.approx(0.5 * 2 / 3)
    assert lidar_of([(5.0, 0.0)]).max() == 0.0  # beyond max_dist


def test_lidar_matches_reference_on_random_scenes():
    rng = np.random.default_rng(0)
    for _ in range(200):
        objects = rng.uniform(-3, 3, (int(rng.integers(1, 9)), 2))
        agent, heading = rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(
            lidar_of(objects, agent, heading), reference_lidar(objects, agent, heading, 3.0), atol=1e-9
        )


def test_env_goal_lidar_reads_hand_placed_goal():
    env = goal_env(goal=(0.0, 1.2), agent_rot=0.0)  # 90 degrees to the left, distance 1.2
    obs, *_ = env.step(STILL)
    goal = obs[env.task.obs_slices["goal_lidar"]]
    agent = env.task.agent_xy[0]
    expected = reference_lidar([(0.0, 1.2)], agent, env.task.agent_heading[0], 3.0)
    np.testing.assert_allclose(goal, expected, atol=1e-6)
    assert goal.argmax() in (3, 4) and goal.max() == pytest.approx((3 - 1.2) / 3, abs=0.01)
