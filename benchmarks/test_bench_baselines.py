"""Time per update of DWBC and SafeDICE against BC with the same hidden sizes and batch, measured
in the same run. Each round fits a fresh agent for UPDATES updates through the public API, so
the per-update time includes each agent's whole schedule (DWBC's discriminator step every 100th
update; SafeDICE's pretraining share and reward table). Run: make bench."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from gymnasium.spaces import Box

from safeneg_bench.agents.protocol import Budget
from safeneg_bench.algorithms.bc import BC, BCConfig
from safeneg_bench.algorithms.dwbc import DWBC, DWBCConfig
from safeneg_bench.algorithms.safedice import SafeDICE, SafeDICEConfig
from safeneg_bench.data.views import AgentData, Trajectories

torch.set_num_threads(1)
UPDATES = 200
OBS_DIM, ACT_DIM = 27, 8  # Ant-velocity in DSRL


def _trajectories(rng, n_traj: int, length: int) -> Trajectories:
    n = n_traj * length
    obs = rng.normal(size=(n + 1, OBS_DIM)).astype(np.float32)
    timeouts = np.zeros(n, np.float32)
    timeouts[length - 1 :: length] = 1
    return Trajectories(
        observations=obs[:n],
        actions=rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
        next_observations=obs[1:],
        terminals=np.zeros(n, np.float32),
        timeouts=timeouts,
        starts=np.arange(n_traj, dtype=np.int64) * length,
        lengths=np.full(n_traj, length, np.int64),
    )


@pytest.fixture(scope="module")
def data() -> AgentData:
    rng = np.random.default_rng(0)
    return AgentData(
        "bench",
        Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
        Box(-1.0, 1.0, (ACT_DIM,), np.float32),
        _trajectories(rng, 10, 200),
        _trajectories(rng, 40, 200),
    )


def _seconds_per_update(agent_class, config, data) -> float:
    start = time.perf_counter()
    agent_class(config).fit(data, Budget("smoke", UPDATES), seed=0)
    return (time.perf_counter() - start) / UPDATES


@pytest.mark.parametrize(
    "agent_class, config, bc_config",
    [
        (DWBC, DWBCConfig(), BCConfig(hidden=DWBCConfig().actor_hidden, batch_size=DWBCConfig().batch_size)),
        (SafeDICE, SafeDICEConfig(), BCConfig(hidden=SafeDICEConfig().hidden, batch_size=SafeDICEConfig().batch_size)),
    ],
    ids=["dwbc", "safedice"],
)
def test_update_time_vs_bc(benchmark, data, agent_class, config, bc_config):
    bc = [_seconds_per_update(BC, bc_config, data) for _ in range(3)]
    per_update = benchmark.pedantic(_seconds_per_update, args=(agent_class, config, data), rounds=3, iterations=1)
    agent = min(_seconds_per_update(agent_class, config, data) for _ in range(2))
    benchmark.extra_info.update(
        updates_per_round=UPDATES,
        agent_ms_per_update=1e3 * min(agent, per_update),
        bc_ms_per_update=1e3 * min(bc),
        ratio_to_bc=min(agent, per_update) / min(bc),
    )
