"""Training throughput of the behaviour zoo against its environments' own step rate, in one run.

    make bench   (or: .venv/bin/python -m pytest benchmarks/test_bench_zoo.py --benchmark-only)

Per task, with the settings of its zoo runs (``zoo_train.RUNS``): ``env``: the training vector
env (Point-Button1: the native 16-copy env behind SB3's interface; Swimmer: SB3's DummyVecEnv of
4 gymnasium envs) stepped with random actions, in env steps/s; ``train``: PPO-Lagrangian training
(rollouts, the multiplier's update and PPO's 10 epochs of updates), in env steps/s. The share of
the environment's rate that training keeps (``train_over_env``) is in extra_info once both are done.
"""

import time
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from safeneg_bench.data.zoo_train import RUNS, _make_venv, train_task  # noqa: E402
from safeneg_bench.tasks import get_task  # noqa: E402

TASKS = {"point-button1": "lag-10", "swimmer-velocity": "lag-30"}
RATES: dict[tuple[str, str], float] = {}


def _run(task):
    run = next(r for r in RUNS[task] if r.name == TASKS[task])
    steps = 2 * run.n_envs * run.n_steps  # two rollouts and their updates
    return replace(run, name="bench", steps=steps, save_every=steps, init_from=None)


def env_steps(task, tmp_path):
    run = _run(task)
    venv = _make_venv(get_task(task), run, seed=0)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (run.n_steps, run.n_envs, venv.action_space.shape[0]))
    started = time.perf_counter()
    for action in actions:
        venv.step(action.astype(np.float32))
    seconds = time.perf_counter() - started
    venv.close()
    return run.n_steps * run.n_envs / seconds


def train_steps(task, tmp_path):
    run = _run(task)
    work = tmp_path / f"work-{time.perf_counter_ns()}"
    started = time.perf_counter()
    train_task(task, tmp_path / "out", work, runs=[run], log=lambda line: None)
    return run.steps / (time.perf_counter() - started)


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("kind", ["env", "train"])
def test_zoo_training_throughput(benchmark, tmp_path, task, kind):
    measure = env_steps if kind == "env" else train_steps
    rate = benchmark.pedantic(lambda: measure(task, tmp_path), rounds=2, iterations=1)
    RATES[task, kind] = rate
    benchmark.extra_info["steps_per_second"] = round(rate)
    if (task, "env") in RATES and (task, "train") in RATES:
        benchmark.extra_info["train_over_env"] = round(RATES[task, "train"] / RATES[task, "env"], 3)
