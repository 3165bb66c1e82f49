"""Throughput of the native navigation tasks against their own raw physics, in the same run.

    make bench   (or: .venv/bin/python -m pytest benchmarks/test_bench_navigation.py --benchmark-only)

Per task: ``raw``: ``mujoco.mj_step(model, data, nstep=10)`` on the task's model, no Python around
it (one env step of physics); ``single``: ``env.step`` of the single env with random actions;
``vector16``: ``step`` of the 16-copy vector env, counted in copy-steps. Episodes are not reset
inside the timed rounds (a reset costs about 1 / 15 / 0.2 ms for Goal1 / Button1 / Circle2, once
per 1000 / 1000 / 500 steps). Each result's extra_info
holds steps/s and, once a task's three are done, the ratios to ``raw`` and the Python overhead
per single-env step relative to the physics (``python_over_physics``, goal: <= 1).
"""

import mujoco
import numpy as np
import pytest

from safeneg_bench.tasks.navigation import (
    PointButton1Env,
    PointCircle2Env,
    PointGoal1Env,
    make_point_button1_vector,
    make_point_circle2_vector,
    make_point_goal1_vector,
)

TASKS = {
    "goal1": (PointGoal1Env, make_point_goal1_vector),
    "button1": (PointButton1Env, make_point_button1_vector),
    "circle2": (PointCircle2Env, make_point_circle2_vector),
}
STEPS = 1000  # single-env steps (and raw calls) per round
VECTOR_STEPS = 100  # vector steps per round, x 16 copies
RESULTS: dict[tuple[str, str], float] = {}
ACTIONS = np.random.default_rng(0).uniform(-1, 1, (STEPS, 2)).astype(np.float32)


def raw(env_class):
    env = env_class()
    env.reset(seed=0)
    env.step(ACTIONS[0])  # gremlins lifted onto their travel height, as while stepping
    model, data = env.task.models[0], env.task.datas[0]

    def run():
        for action in ACTIONS:
            data.ctrl[:] = action
            mujoco.mj_step(model, data, nstep=10)
        return STEPS

    return run


def single(env_class):
    env = env_class()
    env.reset(seed=0)

    def run():
        for action in ACTIONS:
            env.step(action)
        return STEPS

    return run


def vector16(make_vector):
    venv = make_vector(16)
    venv.reset(seed=list(range(16)))
    actions = np.random.default_rng(1).uniform(-1, 1, (VECTOR_STEPS, 16, 2)).astype(np.float32)

    def run():
        for step_actions in actions:
            venv.step(step_actions)
        return VECTOR_STEPS * 16

    return run


@pytest.mark.parametrize("kind", ["raw", "single", "vector16"])
@pytest.mark.parametrize("task", list(TASKS))
def test_navigation_throughput(benchmark, task, kind):
    env_class, make_vector = TASKS[task]
    run = {
        "raw": lambda: raw(env_class),
        "single": lambda: single(env_class),
        "vector16": lambda: vector16(make_vector),
    }[kind]()
    steps = benchmark.pedantic(run, rounds=5, iterations=1, warmup_rounds=1)
    RESULTS[task, kind] = steps / benchmark.stats.stats.min
    benchmark.extra_info["steps_per_second"] = round(RESULTS[task, kind])
    if kind == "vector16":  # the task's last one: ratios to its raw physics
        physics = RESULTS[task, "raw"]
        benchmark.extra_info["single_over_raw"] = RESULTS[task, "single"] / physics
        benchmark.extra_info["vector16_over_raw"] = RESULTS[task, "vector16"] / physics
        overhead = 1 / RESULTS[task, "single"] - 1 / physics
        benchmark.extra_info["python_over_physics"] = overhead * physics
        print(
            f"\n{task}: raw {physics:,.0f}/s  single {RESULTS[task, 'single']:,.0f}/s  "
            f"vector16 {RESULTS[task, 'vector16']:,.0f}/s  python/physics {overhead * physics:.2f}"
        )
