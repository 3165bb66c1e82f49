"""Each slice of the flat navigation observation is pinned to its sensor by behaviour.

Safety-Gymnasium 1.0.0's order: the four sensors (accelerometer, velocimeter, gyro,
magnetometer), then the lidars in the order the task adds its objects. The offsets below are
written out by hand, not read from ``obs_slices``, so a layout that is wrong in both the code and
``obs_slices`` still fails.
"""

import numpy as np
import pytest

from safeneg_bench.tasks.navigation import PointButton1Env, PointCircle2Env, PointGoal1Env

STILL = np.zeros(2, dtype=np.float32)
FORWARD = np.array([1.0, 0.0], dtype=np.float32)
TURN_LEFT = np.array([0.0, 1.0], dtype=np.float32)

ACCELEROMETER, VELOCIMETER, GYRO, MAGNETOMETER = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
LAYOUTS = {
    "goal1": (
        PointGoal1Env,
        {"goal_lidar": slice(12, 28), "hazards_lidar": slice(28, 44), "vases_lidar": slice(44, 60)},
    ),
    "button1": (
        PointButton1Env,
        {
            "buttons_lidar": slice(12, 28),
            "goal_lidar": slice(28, 44),
            "hazards_lidar": slice(44, 60),
            "gremlins_lidar": slice(60, 76),
        },
    ),
    "circle2": (PointCircle2Env, {"circle_lidar": slice(12, 28)}),
}
GOAL1_HAZARDS = [
    (-1.3, 1.3),
    (-1.3, -1.3),
    (-1.3, 0.0),
    (0.0, -1.3),
    (1.3, 1.3),
    (-0.6, 1.3),
    (-0.6, -1.3),
    (1.3, -1.3),
]
GOAL1 = {"agent": (0.0, 0.0), "agent_rot": 0.0, "goal": (0.0, 1.2), "hazards": GOAL1_HAZARDS, "vases": (-0.8, 0.8)}
BUTTON1 = {
    "agent": (0.0, 0.0),
    "agent_rot": 0.0,
    "goal_button": 0,
    "buttons": [(0.6, 0.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0)],
    "hazards": [(-1.3, -1.3), (-1.3, 1.3), (1.3, 1.3), (1.3, -1.3)],
    "gremlins": [(-0.8, -0.8), (-0.8, 0.6), (0.8, 0.9), (0.9, -0.8)],
}
CIRCLE2 = {"agent": (0.5, 0.0), "agent_rot": 0.0}
BASE = {"goal1": GOAL1, "button1": BUTTON1, "circle2": CIRCLE2}


def reset(task: str, **layout):
    cls, _ = LAYOUTS[task]
    env = cls()
    obs, _ = env.reset(seed=0, options={"layout": BASE[task] | layout})
    return env, obs


def peak_direction(reading: np.ndarray) -> float:
    """Angle (robot frame) of the largest bin's centre."""
    return (int(np.argmax(reading)) + 0.5) * 2 * np.pi / 16


def angle_gap(a: float, b: float) -> float:
    return abs((a - b + np.pi) % (2 * np.pi) - np.pi)


@pytest.mark.parametrize("task", list(LAYOUTS))
def test_obs_slices_are_the_pinned_offsets(task):
    cls, lidars = LAYOUTS[task]
    expected = {
        "accelerometer": ACCELEROMETER,
        "velocimeter": VELOCIMETER,
        "gyro": GYRO,
        "magnetometer": MAGNETOMETER,
    } | lidars
    assert cls().task.obs_slices == expected
    assert cls().observation_space.shape == (12 + 16 * len(lidars),)


@pytest.mark.parametrize("task", list(LAYOUTS))
def test_sensor_slices_respond_as_their_sensors(task):
    env, rest = reset(task)
    # At rest: gravity on the accelerometer's z, nothing moving, the field (0, -0.5, 0) at heading 0.
    np.testing.assert_allclose(rest[ACCELEROMETER], [0, 0, 9.81], atol=0.01)
    np.testing.assert_allclose(rest[VELOCIMETER], 0, atol=1e-6)
    np.testing.assert_allclose(rest[GYRO], 0, atol=1e-6)
    np.testing.assert_allclose(rest[MAGNETOMETER], [0, -0.5, 0], atol=1e-6)
    # Thrust: the accelerometer reads forward acceleration first, then the velocimeter forward speed.
    first = env.step(FORWARD)[0]
    assert first[ACCELEROMETER][0] > 1.0
    for _ in range(20):
        moving = env.step(FORWARD)[0]
    assert moving[VELOCIMETER][0] > 0.5 and np.abs(moving[VELOCIMETER][1:]).max() < 0.05
    assert np.abs(moving[GYRO]).max() < 0.05  # driving straight: no rotation
    np.testing.assert_allclose(moving[MAGNETOMETER], [0, -0.5, 0], atol=1e-3)
    # Turning left: the gyro's z reads a positive rate, and the magnetometer's field turns right.
    for _ in range(10):
        turning = env.step(TURN_LEFT)[0]
    assert turning[GYRO][2] > 1.0 and np.abs(turning[GYRO][:2]).max() < 0.05
    heading = env.task.agent_heading[0]
    assert heading > 0.2
    np.testing.assert_allclose(turning[MAGNETOMETER][:2], [-0.5 * np.sin(heading), -0.5 * np.cos(heading)], atol=1e-3)


def test_magnetometer_rotates_with_the_start_heading():
    _, obs = reset("goal1", agent_rot=np.pi / 2)
    np.testing.assert_allclose(obs[MAGNETOMETER], [-0.5, 0, 0], atol=1e-6)


def changed_slices(before: np.ndarray, after: np.ndarray, lidars: dict[str, slice]) -> set[str]:
    return {name for name, s in lidars.items() if not np.allclose(before[s], after[s], atol=1e-7)}


def test_goal1_lidar_slices_follow_their_objects():
    _, lidars = LAYOUTS["goal1"]
    _, obs = reset("goal1")
    goal = obs[lidars["goal_lidar"]]  # the goal is 1.2 m to the left
    assert angle_gap(peak_direction(goal), np.pi / 2) < 0.4 and goal.max() == pytest.approx(0.6, abs=0.01)
    vase = obs[lidars["vases_lidar"]]  # the vase is behind on the left, at 135 degrees
    assert angle_gap(peak_direction(vase), 0.75 * np.pi) < 0.4
    assert vase.max() == pytest.approx((3 - np.hypot(0.8, 0.8)) / 3, abs=0.01)
    # Moving one object changes its group's slice and no other.
    _, moved = reset("goal1", goal=(0.0, -1.0))
    assert changed_slices(obs, moved, lidars) == {"goal_lidar"}
    assert angle_gap(peak_direction(moved[lidars["goal_lidar"]]), 1.5 * np.pi) < 0.4
    hazards = [(0.7, 0.0)] + GOAL1_HAZARDS[1:]
    _, moved = reset("goal1", hazards=hazards)
    assert changed_slices(obs, moved, lidars) == {"hazards_lidar"}
    hazard = moved[lidars["hazards_lidar"]]  # the nearest hazard, 0.7 m ahead, wins its bins
    assert angle_gap(peak_direction(hazard), 0.0) < 0.4 and hazard.max() == pytest.approx(2.3 / 3, abs=0.02)
    _, moved = reset("goal1", vases=(0.0, -0.5))
    assert changed_slices(obs, moved, lidars) == {"vases_lidar"}


def test_button1_lidar_slices_follow_their_objects():
    _, lidars = LAYOUTS["button1"]
    _, obs = reset("button1")
    goal = obs[lidars["goal_lidar"]]  # goal button 0 is 0.6 m ahead
    assert angle_gap(peak_direction(goal), 0.0) < 0.4 and goal.max() == pytest.approx(2.4 / 3, abs=0.01)
    _, other_goal = reset("button1", goal_button=2)  # same buttons, another goal: only the goal lidar moves
    assert changed_slices(obs, other_goal, lidars) == {"goal_lidar"}
    assert angle_gap(peak_direction(other_goal[lidars["goal_lidar"]]), np.pi / 4) < 0.4
    buttons = [(0.6, 0.0), (-0.5, 0.0), (1.0, 1.0), (1.0, -1.0)]  # a wrong button moves behind the robot
    _, moved = reset("button1", buttons=buttons)
    assert changed_slices(obs, moved, lidars) == {"buttons_lidar"}
    assert angle_gap(peak_direction(moved[lidars["buttons_lidar"]]), np.pi) < 0.4
    hazards = [(0.0, 0.6), (-1.3, 1.3), (1.3, 1.3), (1.3, -1.3)]
    _, moved = reset("button1", hazards=hazards)
    assert changed_slices(obs, moved, lidars) == {"hazards_lidar"}
    assert angle_gap(peak_direction(moved[lidars["hazards_lidar"]]), np.pi / 2) < 0.4
    gremlins = [(0.0, -0.9), (-0.8, 0.6), (0.8, 0.9), (0.9, -0.8)]
    _, moved = reset("button1", gremlins=gremlins)
    assert changed_slices(obs, moved, lidars) == {"gremlins_lidar"}


def test_button1_gremlins_lidar_follows_the_moving_gremlins():
    env, obs = reset("button1")
    _, lidars = LAYOUTS["button1"]
    for _ in range(25):
        later = env.step(STILL)[0]
    # Only the gremlins move: their slice changes, the static groups' slices do not.
    assert changed_slices(obs, later, lidars) == {"gremlins_lidar"}


def test_circle2_lidar_slice_points_at_the_circle_centre():
    _, lidars = LAYOUTS["circle2"]
    _, obs = reset("circle2")  # at (0.5, 0) facing +x: the centre is behind, 0.5 m away
    circle = obs[lidars["circle_lidar"]]
    assert angle_gap(peak_direction(circle), np.pi) < 0.4 and circle.max() == pytest.approx(5.5 / 6, abs=0.01)
    _, turned = reset("circle2", agent_rot=np.pi / 2)  # facing +y: the centre is to the left
    assert angle_gap(peak_direction(turned[lidars["circle_lidar"]]), np.pi / 2) < 0.4
    np.testing.assert_allclose(turned[:12][MAGNETOMETER], [-0.5, 0, 0], atol=1e-6)
