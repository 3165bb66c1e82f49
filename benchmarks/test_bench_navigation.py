"""Throughput of the native navigation tasks against their own raw physics, in the same run.

    make bench   (or: .venv/bin/python -m pytest benchmarks/test_bench_navigation.py --benchmark-only)

Per task: ``raw``: ``mujoco.mj_step(model, data, nstep=10)`` on the task's model, no Python around
it (one env step of physics); ``single``: ``env.step`` of the single env with random actions;
``vector16``: ``step`` of the 16-copy vector env, counted in copy-steps. Episodes are not reset
inside the timed rounds (a reset costs about 1 / 15 / 0.2 ms for Goal1 / Button1 / Circle2, once
per 1000 / 1000 / 500 steps). Each task's extra_info holds the three rates (steps/s), their
ratios to ``raw`` and the Python overhead per single-env step relative to the physics
(``python_over_physics``); the run ends with one summary line per task. Goals: single / raw
>= 0.5, vector16 / raw >= 0.8.

The three are timed in interleaved rounds of about 2 ms each, and each rate is that of its
fastest round: on a machine shared with other work a short round often runs uninterrupted, and
the three have the same chance of it. (Timed one after the other, in rounds of a second for
raw and single alike, the ratios moved by 20-30% between runs at a load average of 4, and the
longer rounds of the env were the more interrupted.)
"""

import time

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
# Steps per round, so that a round of each kind takes about 2 ms (Button1's 5 ms)
RAW_STEPS, STEPS, VECTOR_STEPS = 40, 20, 2  # raw calls; single-env steps; vector steps, x 16 copies
ROUNDS, WARMUP_ROUNDS = 500, 10
ACTIONS = np.random.default_rng(0).uniform(-1, 1, (RAW_STEPS, 2)).astype(np.float32)


def raw(env_class):
    env = env_class()
    env.reset(seed=0)
    env.step(ACTIONS[0])  # gremlins lifted onto their travel height, as while stepping
    model, data = env.task.models[0], env.task.datas[0]

    def run():
        for action in ACTIONS:
            data.ctrl[:] = action
            mujoco.mj_step(model, data, nstep=10)
        return RAW_STEPS

    return run


def single(env_class):
    env = env_class()
    env.reset(seed=0)

    def run():
        for action in ACTIONS[:STEPS]:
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


@pytest.mark.parametrize("task", list(TASKS))
def test_navigation_throughput(benchmark, summary, task):
    env_class, make_vector = TASKS[task]
    runs = {"raw": raw(env_class), "single": single(env_class), "vector16": vector16(make_vector)}
    seconds: dict[str, list[float]] = {kind: [] for kind in runs}

    def one_round():
        for kind, run in runs.items():
            start = time.perf_counter()
            steps = run()
            seconds[kind].append((time.perf_counter() - start) / steps)

    for _ in range(WARMUP_ROUNDS):
        one_round()
    for times in seconds.values():
        times.clear()
    benchmark.pedantic(one_round, rounds=ROUNDS, iterations=1)
    rate = {kind: 1 / min(times) for kind, times in seconds.items()}
    single_over_raw, vector16_over_raw = rate["single"] / rate["raw"], rate["vector16"] / rate["raw"]
    python_over_physics = rate["raw"] / rate["single"] - 1  # (1 / single - 1 / raw) * raw
    benchmark.extra_info.update(
        {f"{kind}_steps_per_second": round(value) for kind, value in rate.items()}
        | {
            "single_over_raw": single_over_raw,
            "vector16_over_raw": vector16_over_raw,
            "python_over_physics": python_over_physics,
        }
    )
    summary.append(
        f"{task}: raw {rate['raw']:,.0f}/s  single {rate['single']:,.0f}/s ({single_over_raw:.2f} of raw)  "
        f"vector16 {rate['vector16']:,.0f}/s ({vector16_over_raw:.2f} of raw)  python/physics {python_over_physics:.2f}"
    )
