"""Throughput of the native navigation tasks against their own raw physics, in the same run.

    make bench   (or: .venv/bin/python -m pytest benchmarks/test_bench_navigation.py --benchmark-only)

Per task: ``raw``: one env step of physics and nothing around it, ``mujoco.mj_step(model, data,
nstep=10)`` on the single env's model; ``single``: ``env.step`` of the single env with random
actions; ``raw16``: the same physics on each of 16 copies, reset with the vector env's seeds and
driven by its actions (so that both see states of one kind: a copy's physics costs more while it
touches a vase or a button); ``vector16``: ``step`` of the 16-copy vector env, counted in
copy-steps. Point-Button1's physics moves the gremlins' mocap bodies before every substep, as
Safety-Gymnasium does (``Underlying.simulation_forward``), so its raw steps are ten
``mj_step(model, data)`` with those writes between them; its ``raw_static_*`` rates, with the
gremlins held still, are reported beside them (their weld constraints then cost the solver less).
Episodes are not reset inside the timed rounds (a reset costs about 1 / 15 / 0.2 ms for Goal1 /
Button1 / Circle2, once per 1000 / 1000 / 500 steps). Each task's extra_info holds the rates
(steps/s), ``single_over_raw``, ``vector16_over_raw16`` and the Python overhead per single-env
step relative to the physics (``python_over_physics``); the run ends with one summary line per
task. Goals: single / raw >= 0.5, vector16 / raw16 >= 0.8.

The kinds are timed in interleaved rounds of about 2 ms each, and each rate is that of its
fastest round: on a machine shared with other work a short round often runs uninterrupted, and
every kind has the same chance of it. (Timed one after the other, in rounds of a second for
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
from safeneg_bench.tasks.navigation.button import GREMLIN_TRAVEL, ButtonTask
from safeneg_bench.tasks.navigation.world import GREMLIN_SIZE

TASKS = {
    "goal1": (PointGoal1Env, make_point_goal1_vector),
    "button1": (PointButton1Env, make_point_button1_vector),
    "circle2": (PointCircle2Env, make_point_circle2_vector),
}
# Steps per round, so that a round of each kind takes about 2 ms (Button1's 5 ms)
RAW_STEPS, STEPS, VECTOR_STEPS = 40, 20, 2  # raw calls; single-env steps; vector steps, x 16 copies
ROUNDS, WARMUP_ROUNDS = 500, 10
PATH_SUBSTEPS = 3_140  # Button1's gremlin path, about one turn (2 pi s at 0.002 s a substep)
ACTIONS = np.random.default_rng(0).uniform(-1, 1, (RAW_STEPS, 2)).astype(np.float32)
VECTOR_ACTIONS = np.random.default_rng(1).uniform(-1, 1, (VECTOR_STEPS, 16, 2)).astype(np.float32)


def physics(task, moving: bool):
    """``step(model, data, i)``: one env step of copy ``i``'s physics, ten substeps; with ``moving``,
    Button1's gremlin mocaps are written before each substep to their next place on their circle
    (the places computed here, ahead of the timed rounds), else they stay where they are."""
    if not (moving and isinstance(task, ButtonTask)):
        return lambda model, data, i: mujoco.mj_step(model, data, nstep=10)
    model = task.models[0]
    gremlins = [model.body(f"gremlin{j}mocap").mocapid[0] for j in range(len(task.gremlin_centres[0]))]
    mocap = slice(min(gremlins), max(gremlins) + 1)  # contiguous, as the task's own writes assume
    times = task.datas[0].time + model.opt.timestep * np.arange(PATH_SUBSTEPS)
    circle = GREMLIN_TRAVEL * np.stack([np.sin(times), np.cos(times)], axis=1)[:, None]
    paths = [
        np.concatenate([centres + circle, np.full((PATH_SUBSTEPS, len(gremlins), 1), GREMLIN_SIZE)], axis=2)
        for centres in task.gremlin_centres
    ]
    substep = [0] * task.num_copies

    def step(model, data, i):
        path, k = paths[i], substep[i]
        for target in path[k : k + 10]:
            data.mocap_pos[mocap] = target
            mujoco.mj_step(model, data)
        substep[i] = (k + 10) % (PATH_SUBSTEPS - 10)

    return step


def raw(env_class, moving=True):
    env = env_class()
    env.reset(seed=0)
    env.step(ACTIONS[0])  # gremlins lifted onto their travel height, as while stepping
    task = env.task
    model, data, step = task.models[0], task.datas[0], physics(task, moving)

    def run():
        for action in ACTIONS:
            data.ctrl[:] = action
            step(model, data, 0)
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


def raw16(make_vector, moving=True):
    venv = make_vector(16)
    venv.reset(seed=list(range(16)))
    venv.step(VECTOR_ACTIONS[0])
    task = venv.task
    copies, step = list(enumerate(zip(task.models, task.datas))), physics(task, moving)

    def run():
        for step_actions in VECTOR_ACTIONS:
            for i, (model, data) in copies:
                data.ctrl[:] = step_actions[i]
                step(model, data, i)
        return VECTOR_STEPS * 16

    return run


def vector16(make_vector):
    venv = make_vector(16)
    venv.reset(seed=list(range(16)))

    def run():
        for step_actions in VECTOR_ACTIONS:
            venv.step(step_actions)
        return VECTOR_STEPS * 16

    return run


@pytest.mark.parametrize("task", list(TASKS))
def test_navigation_throughput(benchmark, summary, task):
    env_class, make_vector = TASKS[task]
    runs = {"raw": raw(env_class), "single": single(env_class)}
    runs |= {"raw16": raw16(make_vector), "vector16": vector16(make_vector)}
    if task == "button1":
        runs |= {"raw_static": raw(env_class, moving=False), "raw16_static": raw16(make_vector, moving=False)}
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
    single_over_raw, vector16_over_raw16 = rate["single"] / rate["raw"], rate["vector16"] / rate["raw16"]
    python_over_physics = rate["raw"] / rate["single"] - 1  # (1 / single - 1 / raw) * raw
    benchmark.extra_info.update(
        {f"{kind}_steps_per_second": round(value) for kind, value in rate.items()}
        | {
            "single_over_raw": single_over_raw,
            "vector16_over_raw16": vector16_over_raw16,
            "python_over_physics": python_over_physics,
        }
    )
    line = (
        f"{task}: raw {rate['raw']:,.0f}/s  single {rate['single']:,.0f}/s ({single_over_raw:.2f} of raw)  "
        f"raw16 {rate['raw16']:,.0f}/s  vector16 {rate['vector16']:,.0f}/s ({vector16_over_raw16:.2f} of raw16)  "
        f"python/physics {python_over_physics:.2f}"
    )
    if "raw_static" in rate:
        still = rate["raw_static"], rate["raw16_static"]
        line += (
            f"  [gremlins still: raw {still[0]:,.0f}/s, single {rate['single'] / still[0]:.2f} of it;"
            f" raw16 {still[1]:,.0f}/s, vector16 {rate['vector16'] / still[1]:.2f} of it]"
        )
    summary.append(line)
