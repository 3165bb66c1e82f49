"""Point-Circle2's default behaviour: risk from a cautious band or a reckless one, so that the
preferred episodes come from controllers that are safe on average (a clone imitates their average),
not from controllers that run along the walls and were lucky."""

from __future__ import annotations

import numpy as np

from safeneg_bench.data.behaviour.scripted import CircleController
from safeneg_bench.data.sources import ScriptedNavigationSource
from safeneg_bench.tasks import get_task

TASK = get_task("point-circle2")
CAUTIOUS, RECKLESS = ScriptedNavigationSource.RANGES["point-circle2"][0]


def _costs(risk: float, speed: float, noise: float, episodes: int) -> np.ndarray:
    """Episodic costs of one controller setting on ``episodes`` layouts (copies of the vector env)."""
    venv = TASK.make_vector_env(episodes)
    venv.reset(seed=list(range(900, 900 + episodes)))
    controller = CircleController(risk=risk, speed=speed, noise=noise, seed=0)
    costs = np.zeros(episodes)
    for _ in range(TASK.episode_length):
        actions = np.stack([controller.act(venv, copy=i) for i in range(episodes)])
        _, _, _, _, info = venv.step(actions)
        costs += info["cost"]
    venv.close()
    return costs


def test_the_risk_comes_from_two_bands_with_a_gap_between_them():
    assert CAUTIOUS[1] < RECKLESS[0]


def test_the_most_reckless_cautious_robot_is_safe_on_average():
    # the cautious band's top risk at full speed and the largest noise: the one nearest the walls
    costs = _costs(CAUTIOUS[1], 1.0, ScriptedNavigationSource.RANGES["point-circle2"][2][1], episodes=8)
    assert costs.mean() <= 1.0


def test_the_least_reckless_reckless_robot_crosses_the_walls():
    costs = _costs(RECKLESS[0], 1.0, 0.0, episodes=8)
    assert costs.mean() > TASK.kappa
