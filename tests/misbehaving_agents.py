"""Agents that break the protocol in one way each, loaded by path in the tests."""

from dataclasses import dataclass

import numpy as np


@dataclass
class NoConfig:
    pass


class _Base:
    name = "misbehaving"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.name = cls.__name__.lower()  # each agent's results under its own name
    citation = "none"
    config_class = NoConfig
    updates_per_profile = {"smoke": 1, "quick": 1, "paper": 1}

    def __init__(self, config=None):
        self.config = config or NoConfig()
        self.act_dim = 8

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        self.act_dim = data.action_space.shape[0]

    def save(self, path):
        np.save(path, np.array([self.act_dim]))

    def load(self, path):
        self.act_dim = int(np.load(str(path) if str(path).endswith(".npy") else f"{path}.npy")[0])


class WrongShape(_Base):
    def act(self, observations):
        return np.zeros((len(observations), self.act_dim + 1), np.float32)


class NaNActions(_Base):
    def act(self, observations):
        return np.full((len(observations), self.act_dim), np.nan, np.float32)


class OutOfBounds(_Base):
    def act(self, observations):
        return np.full((len(observations), self.act_dim), 3.0, np.float32)


class RaisesInFit(_Base):
    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        raise RuntimeError("this agent cannot learn\nsecond line of detail")

    def act(self, observations):
        return np.zeros((len(observations), self.act_dim), np.float32)


class Zero(_Base):
    """A well-behaved agent: always the zero action."""

    def act(self, observations):
        return np.zeros((len(observations), self.act_dim), np.float32)


class ExitsInFit(Zero):
    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import sys

        sys.exit(0)


class DiesInFit(Zero):
    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import os

        os._exit(3)


class HangsInFit(Zero):
    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import time

        time.sleep(600)


class BadTrainLog(Zero):
    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        super().fit(data, budget, seed)
        return [{"loss": 1.0}]


class NoLoad:
    name = "no-load"
    citation = "none"
    config_class = NoConfig
    updates_per_profile = {"smoke": 1, "quick": 1, "paper": 1}
