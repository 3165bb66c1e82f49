"""The shared training loop (safeneg_bench.agents.training): what fit_seeds does around an
agent's prepare and update."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from helpers import toy_agent_data
from safeneg_bench.agents.nn import log_steps
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.training import Trainer


class Counting(Trainer):
    """Logs each update's step and one draw of each seed's rng; holds a module and training state."""

    name = "counting"
    training_state = ("_steps_done",)

    def __init__(self):
        self.prepared = None

    def prepare(self, data, updates):
        self.prepared = (len(data), updates, self.device)
        self.net = nn.Linear(1, 1)
        self._steps_done = []

    def update(self, step):
        self._steps_done.append(step)
        draws = [float(rng.integers(0, 1000)) for rng in self.rngs]
        return {"step": torch.full((len(self.seeds),), float(step)), "draw": torch.tensor(draws)}

    def seed_agent(self, k):
        return self


def test_fit_seeds_seeds_updates_logs_and_cleans_up():
    data = [toy_agent_data(seed=s) for s in (0, 1)]
    checkpoints = []
    agent = Counting()
    logs = agent.fit_seeds(data, Budget("test", 40, checkpoints=(10, 30)), [5, 7], on_checkpoint=checkpoints.append)
    assert agent.prepared == (2, 40, torch.device("cpu")) and agent.seeds == [5, 7]
    assert checkpoints == [10, 30]
    assert [entry["update"] for entry in logs[0]] == sorted(log_steps(40))
    expected = {seed: np.random.default_rng(seed).integers(0, 1000, 40) for seed in (5, 7)}
    for log, seed in zip(logs, (5, 7)):  # seed k's draws come from default_rng(seeds[k]) alone
        assert [entry["draw"] for entry in log] == [float(expected[seed][e["update"] - 1]) for e in log]
        assert all(entry["step"] == entry["update"] for entry in log)
    assert not hasattr(agent, "_steps_done") and not hasattr(agent, "rngs")
    assert not agent.net.training


def test_fit_is_a_stack_of_one():
    agent = Counting()
    log = agent.fit(toy_agent_data(), Budget("test", 20), seed=3)
    assert [entry["update"] for entry in log] == sorted(log_steps(20)) and agent.seeds == [3]


def test_an_agent_without_its_update_cannot_be_built_and_says_which_hook_it_lacks():
    class NoUpdate(Trainer):
        name = "no-update"

        def prepare(self, data, updates):
            """Sets nothing up: the class exists to lack ``update``."""

    with pytest.raises(TypeError, match="NoUpdate with abstract method update"):
        NoUpdate()
