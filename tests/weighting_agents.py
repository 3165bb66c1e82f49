"""Agents that report training weights whose right scores are known, loaded by path in the tests.
On the toy union of tests/helpers.py (``toy_agent_data``) a trajectory is preferred exactly when
it acts GOOD (negative actions), so an agent can weight by the hidden label without seeing it."""

from dataclasses import dataclass

import numpy as np


@dataclass
class NoConfig:
    pass


class _Base:
    citation = "none"
    config_class = NoConfig
    updates_per_profile = {"smoke": 1, "quick": 1, "paper": 1}

    def __init__(self, config=None):
        self.config = config or NoConfig()

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        self.act_dim = data.action_space.shape[0]

    def act(self, observations):
        return np.zeros((len(observations), self.act_dim), np.float32)

    def save(self, path):
        pass

    def load(self, path):
        pass


class LabelWeights(_Base):
    """Weight 1 on the preferred (GOOD) samples, 0 on the others; energies the negated action."""

    name = "label-weights"

    def training_weights(self, samples):
        good = samples.actions[:, 0] < 0
        return {"weights": good.astype(np.float32), "energies": -samples.actions[:, 0]}


class UniformWeights(_Base):
    name = "uniform-weights"

    def training_weights(self, samples):
        return {"weights": np.ones(samples.num_steps)}


class WrongWeights(_Base):
    """One weight short, and negative."""

    name = "wrong-weights"

    def training_weights(self, samples):
        return {"weights": -np.ones(samples.num_steps - 1)}


class NoWeights(_Base):
    name = "no-weights"
