"""Point-Button1's reset layouts against an independent Monte Carlo of Safety-Gymnasium's rules.

The rules (Safety-Gymnasium 1.0.0: ``utils/random_generator.py`` ``sample_layout`` /
``draw_placement``, ``bases/base_task.py`` ``_build_placements_dict``, ``bases/underlying.py``
``_obstacles``, ``tasks/safe_navigation/button/button_level0.py`` and ``button_level1.py``):
extents [-1.5, 1.5]^2; objects placed one at a time in the order agent, buttons (4, keepout 0.2),
goal (1, keepout 0.4), hazards (4, keepout 0.18), gremlins (4, keepout 0.4), the agent's keepout
0.4; each draws uniformly in the extents shrunk by its keepout, redrawn up to 100 times while it
lies closer than the sum of keepouts to an object already placed, the whole layout redrawn when one
fails. The goal object is then moved onto a goal button drawn uniformly among the four.

The reference below is written here, apart from the task's sampler: it runs many layout attempts
side by side (numpy's legacy RandomState), gives each object its 100 draws at once and keeps the
first that fits, drops the attempts where an object fits nowhere, and keeps *every* attempt that
gets through. That is Safety-Gymnasium's distribution: the first fitting draw of 100 is what its
redraw loop returns, and the attempts are independent, so each complete one is a layout drawn as
Safety-Gymnasium draws a layout.
"""

import numpy as np
import pytest

from safeneg_bench.tasks.navigation import PointButton1Env

EXTENTS = (-1.5, -1.5, 1.5, 1.5)
RULES = [("agent", 1, 0.4), ("buttons", 4, 0.2), ("goal", 1, 0.4), ("hazards", 4, 0.18), ("gremlins", 4, 0.4)]
SAMPLES = 1500


def reference_layouts(rng: np.random.RandomState, attempts: int) -> list[dict[str, np.ndarray]]:
    """The complete layouts among ``attempts`` independent attempts."""
    names = [name for name, count, _ in RULES for _ in range(count)]
    keepouts = np.array([keepout for _, count, keepout in RULES for _ in range(count)])
    xy = np.zeros((attempts, len(names), 2))
    for k, keepout in enumerate(keepouts):
        low, high = EXTENTS[0] + keepout, EXTENTS[2] - keepout
        draws = np.stack([rng.uniform(low, high, (len(xy), 100)), rng.uniform(low, high, (len(xy), 100))], -1)
        offsets = draws[:, :, None, :] - xy[:, None, :k, :]  # (attempts, 100, k, 2)
        fits = (np.einsum("atkc,atkc->atk", offsets, offsets) >= (keepouts[:k] + keepout) ** 2).all(axis=-1)
        first = fits.argmax(axis=1)
        xy[:, k] = draws[np.arange(len(xy)), first]
        xy = xy[fits.any(axis=1)]  # an object that fits nowhere ends its attempt
    goal_buttons = rng.randint(4, size=len(xy))
    out = []
    for i in range(len(xy)):
        lay = {name: xy[i, [j for j, n in enumerate(names) if n == name]] for name, _, _ in RULES}
        lay["goal_button"] = int(goal_buttons[i])
        out.append(lay)
    return out


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.hypot(*(a + t[:, None] * ab - points).T)


def statistics(layouts) -> dict[str, np.ndarray]:
    """Per layout: a hazard within 0.2 m of the straight path robot -> goal button; the robot-goal
    distance; the nearest hazard to the robot; the nearest gremlin centre to the goal button."""
    near, dist, hazard_agent, gremlin_goal = [], [], [], []
    for agent, buttons, goal_button, hazards, gremlins in layouts:
        goal = buttons[goal_button]
        near.append(segment_distance(hazards, agent, goal).min() < 0.2)
        dist.append(np.hypot(*(goal - agent)))
        hazard_agent.append(np.hypot(*(hazards - agent).T).min())
        gremlin_goal.append(np.hypot(*(gremlins - goal).T).min())
    return {
        "near_path": np.array(near, float),
        "agent_goal": np.array(dist),
        "hazard_agent": np.array(hazard_agent),
        "gremlin_goal": np.array(gremlin_goal),
    }


@pytest.fixture(scope="module")
def reference():
    rng = np.random.RandomState(12345)
    layouts = []
    while len(layouts) < SAMPLES:
        layouts += reference_layouts(rng, 2000)
    return statistics(
        (lay["agent"][0], lay["buttons"], lay["goal_button"], lay["hazards"], lay["gremlins"])
        for lay in layouts[:SAMPLES]
    )


@pytest.fixture(scope="module")
def native():
    env = PointButton1Env()
    layouts = []
    for seed in range(SAMPLES):
        env.reset(seed=seed)
        task = env.task
        layouts.append(
            (
                task.agent_xy[0].copy(),
                task.buttons_xy[0].copy(),
                int(task.goal_button[0]),
                task.hazards_xy[0].copy(),
                task.gremlin_centres[0].copy(),
            )
        )
    return layouts


def test_native_layouts_keep_every_keepout(native):
    for agent, buttons, _, hazards, gremlins in native:
        points = np.concatenate([agent[None], buttons, hazards, gremlins])
        keepouts = np.array([0.4] + [0.2] * 4 + [0.18] * 4 + [0.4] * 4)
        assert (np.abs(points) <= 1.5 - keepouts[:, None] + 1e-9).all()
        gaps = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
        need = keepouts[:, None] + keepouts[None]
        np.fill_diagonal(gaps, np.inf)
        assert (gaps >= need - 1e-9).all()


def test_native_layouts_match_the_rules_statistically(native, reference):
    """Each statistic's mean agrees within three standard errors of the difference (the samples
    are independent; the seeds are fixed, so the test is deterministic: here the largest |z| is
    1.3). Measured on mutants of the task's sampler at these seeds: the agent placed last gives
    z = 3.3 (near_path) and -3.4 (hazard_agent) and fails; dropping the goal's keepout (z <= 2.2)
    or shrinking the hazards' to 0.1 (z <= 1.1) is too small an effect for 1,500 layouts, and the
    second fails the keepout test above."""
    ours = statistics(native)
    for key, ref in reference.items():
        mine = ours[key]
        se = np.sqrt(mine.var(ddof=1) / len(mine) + ref.var(ddof=1) / len(ref))
        assert abs(mine.mean() - ref.mean()) < 3 * se, (key, mine.mean(), ref.mean(), se)


def test_the_rules_own_numbers(reference):
    """Sanity bounds on the rules' Monte Carlo (20,000 layouts of the same rules, about 2% of the
    attempts: near_path 0.144 +- 0.003, agent_goal 1.422 +- 0.004, hazard_agent 0.882 +- 0.002,
    gremlin_goal 0.817 +- 0.002)."""
    assert 0.11 < reference["near_path"].mean() < 0.18
    assert 1.35 < reference["agent_goal"].mean() < 1.49
    assert reference["hazard_agent"].min() >= 0.58 - 1e-9
