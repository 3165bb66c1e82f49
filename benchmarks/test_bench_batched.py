"""Seed stacks: the time of one update of K seeds trained as one stacked model (``fit_seeds``)
over one update of a single seed, for every built-in agent with its default (published) sizes,
K = 1, 3, 5, measured in the same run on one torch thread.

The time of each update comes from ``on_checkpoint``, called after every update: the median
over the updates after a short warm-up is the agent's typical update (for SafeDICE the main
phase; DWBC's discriminator learns at every update of so short a budget). Times are the CPU
time of the training thread (``time.thread_time``), which other processes on the cores change
less than the wall clock. The K of one agent are timed in interleaved rounds, so machine load
affects them alike; the ratios are in extra_info and printed. Goal on CPU: 3 seeds in at most
1.6x the time of one.

How close an update comes to the core's rate for matrix products: ``sgemm_fraction_k1`` and
``sgemm_fraction_k3``, the matrix-product FLOPs of one update of K seeds over its time, as a
share of the FLOP rate of a large single-thread sgemm measured in each round of the same run
(1.0: the update were all matrix products, at that rate).

Two numbers say how far stacking can go on this core, both from the same run:
- ``fixed_fraction``: the share of one seed's update that did not grow with K,
  (3 - ratio_k3) / 2 if time = fixed + K * per_seed. A K = 3 ratio of 1.6 needs 0.7.
- ``matmul_floor_k3``: three seeds' matrix-product FLOPs (``torch.utils.flop_counter``'s formulas) at the
  FLOP rate of a large single-thread sgemm measured here, over one seed's update time: the
  ratio if everything but the matrix products were free and they ran at the core's peak.

    .venv/bin/python -m pytest benchmarks/test_bench_batched.py --benchmark-only -s
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.registry import BUILTIN_AGENTS, REFERENCE_AGENT, resolve_agent
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ContrastSource, record_episodes
from safeneg_bench.tasks import get_task

STACKS = (1, 3, 5)
UPDATES, WARMUP, ROUNDS = 40, 8, 2


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the "one core" of a sweep's job
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def seed_data():
    """Each seed's own split of one small real pool, as a sweep's seeds have."""
    pool = record_episodes(get_task("point-goal1"), ContrastSource(), 30, seed=0)
    split = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)
    return [for_agent(pool, make_split(pool, split, seed)) for seed in range(max(STACKS))]


def sgemm_flops_per_second() -> float:
    """One thread's FLOP rate on a 1024^3 single-precision matrix product, by its CPU time."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    start, n = time.thread_time(), 20
    for _ in range(n):
        a @ b
    return 2 * 1024**3 * n / (time.thread_time() - start)


def _agent(agent_class):
    agent = agent_class()
    if hasattr(agent.config, "log_points"):  # the diagnostics' extra passes are not an update's cost
        agent.config = dataclasses.replace(agent.config, log_points=2)
    return agent


def update_seconds(agent_class, data: list, seeds: int) -> list[float]:
    """The CPU time of each update of one ``fit_seeds`` of ``seeds`` seeds, past the warm-up."""
    marks: list[float] = []
    budget = Budget("bench", UPDATES, checkpoints=tuple(range(1, UPDATES + 1)))
    start = time.thread_time()
    _agent(agent_class).fit_seeds(
        data[:seeds], budget, list(range(seeds)), on_checkpoint=lambda u: marks.append(time.thread_time())
    )
    return list(np.diff([start, *marks])[WARMUP:])


class _MatmulFlops(TorchDispatchMode):
    """Adds up the FLOPs of every operation torch has a formula for (matrix products). Not
    ``FlopCounterMode``: its module tracking refuses ``autograd.grad`` (SafeDICE's penalty)."""

    def __init__(self):
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        formula = flop_registry.get(func._overloadpacket)
        if formula is not None:
            self.total += formula(*args, **kwargs, out_val=out)
        return out


def matmul_flops_per_update(agent_class, data: list) -> float:
    """Matrix-product FLOPs of one single-seed update, averaged over the updates past the
    warm-up (those ``update_seconds`` times)."""
    counter = _MatmulFlops()

    def restart(update: int) -> None:
        if update == WARMUP:
            counter.total = 0

    budget = Budget("bench", UPDATES, checkpoints=(WARMUP,))
    with counter:
        _agent(agent_class).fit_seeds(data[:1], budget, [0], on_checkpoint=restart)
    return counter.total / (UPDATES - WARMUP)


@pytest.mark.parametrize("name", [n for n in BUILTIN_AGENTS if n != REFERENCE_AGENT])
def test_stacked_update_time_over_one_seed(benchmark, seed_data, name):
    agent_class = resolve_agent(name).load()
    times: dict[int, list[float]] = {k: [] for k in STACKS}
    rates = []
    for _ in range(ROUNDS):  # interleaved: sgemm, K = 1, 3, 5, sgemm, K = 1, 3, 5
        rates.append(sgemm_flops_per_second())
        for k in STACKS:
            times[k] += update_seconds(agent_class, seed_data, k)
    sgemm = float(np.median(rates))
    benchmark.pedantic(update_seconds, args=(agent_class, seed_data, 3), rounds=1, iterations=1)
    median_ms = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
    info = {f"update_ms_k{k}": round(ms, 3) for k, ms in median_ms.items()}
    info.update({f"ratio_k{k}_over_k1": round(median_ms[k] / median_ms[1], 2) for k in STACKS})
    flops = matmul_flops_per_update(agent_class, seed_data)
    info["fixed_fraction"] = round((3 - median_ms[3] / median_ms[1]) / 2, 2)
    info["matmul_floor_k3"] = round(3 * flops / sgemm / (median_ms[1] / 1e3), 2)
    info.update({f"sgemm_fraction_k{k}": round(k * flops / (median_ms[k] / 1e3) / sgemm, 2) for k in (1, 3)})
    info["matmul_gflop_per_update"] = round(flops / 1e9, 3)
    info["sgemm_gflop_per_s"] = round(sgemm / 1e9, 1)
    benchmark.extra_info.update(info)
    print(f"\n{name}: " + ", ".join(f"{key} {value}" for key, value in info.items()))
