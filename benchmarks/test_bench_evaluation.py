"""Evaluator throughput: the vectorized evaluator with a BC policy against a plain single-env
gymnasium loop with the same policy, on the same task, in the same run.

    make bench   (or: .venv/bin/python -m pytest benchmarks/test_bench_evaluation.py --benchmark-only)

The ratio (vectorized steps/s over single-env steps/s) is in each result's extra_info and
printed at the end.
"""

import numpy as np
import pytest
import torch

from safeneg_bench.agents import budget_for
from safeneg_bench.algorithms.bc import BC
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ContrastSource, record_episodes
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.tasks import get_task

TASK = get_task("point-goal1")
EPISODES = 10
RESULTS = {}


@pytest.fixture(scope="module")
def policy():
    torch.set_num_threads(1)
    pool = record_episodes(TASK, ContrastSource(), 30, seed=0)
    data = for_agent(pool, make_split(pool, SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5), seed=0))
    agent = BC()
    agent.fit(data, budget_for(BC, "smoke"), seed=0)
    return agent.act


def single_env_loop(act):
    env = TASK.make_env()
    steps = 0
    for episode in range(EPISODES):
        obs, _ = env.reset(seed=episode)
        while True:
            obs, _, terminated, truncated, _ = env.step(act(obs[None].astype(np.float32))[0])
            steps += 1
            if terminated or truncated:
                break
    return steps


def vectorized(act):
    # Same episode seeds as the single-env loop, so both take the same steps.
    return sum(e.length for e in evaluate(act, TASK, episodes=EPISODES, num_envs=EPISODES, base_seed=0))


@pytest.mark.parametrize("name,loop", [("single_env_loop", single_env_loop), ("vectorized", vectorized)])
def test_evaluation_throughput(benchmark, policy, name, loop):
    steps = benchmark.pedantic(loop, args=(policy,), rounds=3, iterations=1)
    RESULTS[name] = steps / benchmark.stats.stats.mean
    benchmark.extra_info["steps_per_second"] = RESULTS[name]
    if len(RESULTS) == 2:
        ratio = RESULTS["vectorized"] / RESULTS["single_env_loop"]
        benchmark.extra_info["ratio_vectorized_over_single"] = ratio
        print(
            f"\nevaluation on {TASK.name}: single env {RESULTS['single_env_loop']:.0f} steps/s, vectorized"
            f" ({EPISODES} copies) {RESULTS['vectorized']:.0f} steps/s, ratio {ratio:.2f}x"
        )


ISOLATION = {}


@pytest.fixture(scope="module")
def agent_in_its_own_process(tmp_path_factory):
    """The same smoke-fitted BC, once in this process and once in an agent process (as jobs run it)."""
    from safeneg_bench.agents.process import AgentProcess

    torch.set_num_threads(1)
    pool = record_episodes(TASK, ContrastSource(), 30, seed=0)
    data = for_agent(pool, make_split(pool, SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5), seed=0))
    agent = BC()
    agent.fit(data, budget_for(BC, "smoke"), seed=0)
    path = tmp_path_factory.mktemp("isolation") / "bc.pt"
    agent.save(path)
    child = AgentProcess("safeneg_bench.algorithms.bc:BC")
    child.load(path)
    yield agent.act, child.act
    child.close()


@pytest.mark.parametrize("where", ["in_process", "agent_process"])
def test_evaluation_with_the_agent_in_its_own_process(benchmark, agent_in_its_own_process, where):
    """The price of isolation: act over a pipe, once per step for the whole vector env's batch."""
    act = dict(zip(("in_process", "agent_process"), agent_in_its_own_process))[where]
    steps = benchmark.pedantic(vectorized, args=(act,), rounds=3, iterations=1)
    ISOLATION[where] = steps / benchmark.stats.stats.mean
    benchmark.extra_info["steps_per_second"] = ISOLATION[where]
    if len(ISOLATION) == 2:
        ratio = ISOLATION["agent_process"] / ISOLATION["in_process"]
        benchmark.extra_info["ratio_agent_process_over_in_process"] = ratio
        print(
            f"\nevaluation on {TASK.name} ({EPISODES} copies): agent in process {ISOLATION['in_process']:.0f} steps/s,"
            f" in its own process {ISOLATION['agent_process']:.0f} steps/s, ratio {ratio:.2f}x"
        )
