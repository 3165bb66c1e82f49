"""Every registered built-in agent keeps the Agent protocol on a real pool: fit with the smoke
budget, act (shape, float32, finite, inside the bounds, deterministic), save and load on a fresh
instance acting the same, and a training log in the harness's format."""

import pytest

from helpers import smoke_fit
from safeneg_bench.agents.protocol import train_log_from
from safeneg_bench.agents.registry import BUILTIN_AGENTS, resolve_agent


@pytest.mark.parametrize("name", sorted(BUILTIN_AGENTS))
def test_builtin_agent_keeps_the_protocol(name, tiny_data, tmp_path):
    agent_class = resolve_agent(name).load()
    log = train_log_from(smoke_fit(agent_class, tiny_data, tmp_path), name)
    updates = agent_class.updates_per_profile["smoke"]
    assert len(log) >= 10 and log[-1]["update"] == updates  # spread over training, up to its end
    assert all(a["update"] < b["update"] for a, b in zip(log, log[1:]))
