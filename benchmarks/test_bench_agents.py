"""Cost of one NOPE / IPL update against one BC update with the same hidden sizes and the same
number of (s, a) samples, measured in the same run on one torch thread.

BC's update is bc.py's loop body (DeterministicActor forward, MSE, backward, Adam step). The BC
batch is the agent's per-update step count: NOPE's flow batch (flow_batch_size x H steps), IPL's
stacked batch (two sides of the preference pairs plus the unlabeled steps). Each test benchmarks
the agent's update with pytest-benchmark and times the BC update with the same timer, rounds
interleaved, so machine load affects both alike; the ratio of medians is in extra_info.

    .venv/bin/python -m pytest benchmarks/test_bench_agents.py --benchmark-only \
        --benchmark-columns=median,mean,stddev,rounds
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from safeneg_bench.algorithms.bc import DeterministicActor
from safeneg_bench.algorithms.ipl import IPL
from safeneg_bench.algorithms.nope import NOPE
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ContrastSource, record_episodes
from safeneg_bench.tasks import get_task

ROUNDS = 60


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the "one core" of the quick profile
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def data():
    pool = record_episodes(get_task("point-goal1"), ContrastSource(), 30, seed=0)
    return for_agent(pool, make_split(pool, SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5), seed=0))


def bc_update(data, hidden: tuple[int, ...], batch_size: int):
    """One closure = one BC gradient update, as algorithms/bc.py does it."""
    union = data.union
    actor = DeterministicActor(
        union.observations.shape[1], union.actions.shape[1], hidden, data.action_space.low, data.action_space.high
    )
    actor.normalizer.fit(union.observations)
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)
    observations, actions = torch.tensor(union.observations), torch.tensor(union.actions)
    rng = np.random.default_rng(0)

    def update():
        batch = torch.as_tensor(union.sample_steps(rng, batch_size))
        loss = ((actor(observations[batch]) - actions[batch]) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return update


def compare(benchmark, agent_update, baseline_update) -> dict:
    """Benchmark agent_update; time baseline_update between its rounds; report both medians."""
    baseline_times = []

    def setup():
        start = time.perf_counter()
        baseline_update()
        baseline_times.append(time.perf_counter() - start)

    for _ in range(5):  # warm both up (allocator, Adam state)
        baseline_update()
        agent_update()
    benchmark.pedantic(agent_update, setup=setup, rounds=ROUNDS, iterations=1)
    agent_ms = benchmark.stats.stats.median * 1e3
    baseline_ms = float(np.median(baseline_times)) * 1e3
    info = {
        "agent_update_ms": round(agent_ms, 3),
        "bc_update_ms": round(baseline_ms, 3),
        "ratio_agent_over_bc": round(agent_ms / baseline_ms, 2),
    }
    benchmark.extra_info.update(info)
    return info


@pytest.mark.parametrize("phase", ["joint", "warmup"])
def test_nope_update_vs_bc(benchmark, data, phase):
    agent = NOPE()
    agent.start([data], [0], updates=NOPE.updates_per_profile["paper"])  # a stack of one seed, as fit
    step = agent._warmup + 1 if phase == "joint" else 1
    cfg = agent.config
    info = compare(
        benchmark, lambda: agent.update(step), bc_update(data, cfg.flow_hidden, cfg.flow_batch_size * cfg.horizon)
    )
    benchmark.extra_info["phase"] = phase
    if phase == "joint":
        assert info["ratio_agent_over_bc"] < 6  # target <= 4; fail only on a clear regression


def test_ipl_update_vs_bc(benchmark, data):
    agent = IPL()
    agent.start([data], [0], updates=IPL.updates_per_profile["paper"])
    cfg = agent.config
    steps = 2 * cfg.preference_batch_size * cfg.horizon + cfg.batch_size
    compare(benchmark, lambda: agent.update(1), bc_update(data, cfg.hidden, steps))
