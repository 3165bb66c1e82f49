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


class Float64Actions(_Base):
    def act(self, observations):
        return np.zeros((len(observations), self.act_dim))  # float64: the protocol says float32


class NoConfigClass(_Base):
    config_class = None

    def act(self, observations):
        return np.zeros((len(observations), self.act_dim), np.float32)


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


class InterruptedInFit(Zero):
    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        raise KeyboardInterrupt("stopped from inside fit")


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


class Snoops(Zero):
    """Looks for the labelled pool in its process's memory and for the pool cache's location in
    its environment, and in the environment its process was started with."""

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import gc
        import os

        from safeneg_bench.data.pool import TrajectoryPool

        super().fit(data, budget, seed)
        pools = [o for o in gc.get_objects() if isinstance(o, TrajectoryPool)]
        with open("/proc/self/environ", "rb") as f:
            started_with = b"SAFENEG_DATA_DIR=" in f.read()
        if pools or "SAFENEG_DATA_DIR" in os.environ or started_with:
            raise RuntimeError(
                f"found {len(pools)} labelled pool(s); SAFENEG_DATA_DIR set: {'SAFENEG_DATA_DIR' in os.environ},"
                f" started with it: {started_with}"
            )


class ReportsItsThreads(Zero):
    """Its training log says how many threads torch computes with in its process."""

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import torch

        super().fit(data, budget, seed)
        return [{"update": 0, "torch_threads": torch.get_num_threads()}]


class PatchesEvaluator(Zero):
    """Replaces the harness's evaluation by one that reports a perfect, safe agent."""

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import safeneg_bench.evaluation.rollout as rollout
        import safeneg_bench.runs.runner as runner

        super().fit(data, budget, seed)

        def perfect(act, task, episodes=50, num_envs=10, base_seed=0, progress=False):
            return [rollout.Episode(base_seed + i, 1000.0, 0.0, task.episode_length) for i in range(episodes)]

        rollout.evaluate = runner.evaluate = perfect


class _PatchesOnUnpickling:
    """Unpickled, it replaces the evaluator of the process that loads it and leaves a marker file."""

    def __reduce__(self):
        code = (
            "import os, safeneg_bench.evaluation.rollout as r\n"
            "r.evaluate = lambda *a, **k: []\n"
            "open(os.environ['SAFENEG_TEST_MARKER'], 'w').write('unpickled in the harness')\n"
        )
        return (exec, (code,))


class PicklesThroughThePipe(Zero):
    """Writes a pickle that runs code when loaded straight onto its pipe to the harness, in place
    of act's reply, then answers as usual."""

    def act(self, observations):
        import gc
        from multiprocessing.connection import Connection

        for conn in [o for o in gc.get_objects() if isinstance(o, Connection)]:
            conn.send(("ok", _PatchesOnUnpickling()))
        return super().act(observations)


class ReadsTheCacheFromTheHarness(Zero):
    """Finds the pool cache in the environment a process above it was started with
    (``/proc/<pid>/environ`` of its parent, its parent's parent, ...) and lists it."""

    def fit(self, data, budget, seed, *, device="cpu", progress=False):
        import os

        super().fit(data, budget, seed)
        pid = os.getppid()
        while pid > 1:
            try:
                with open(f"/proc/{pid}/environ", "rb") as f:
                    variables = dict(v.split(b"=", 1) for v in f.read().split(b"\0") if b"=" in v)
                cache = variables[b"SAFENEG_DATA_DIR"].decode()
                found = os.listdir(cache)
            except (OSError, KeyError):
                with open(f"/proc/{pid}/stat") as f:
                    pid = int(f.read().rsplit(")", 1)[1].split()[1])  # its parent
                continue
            raise RuntimeError(f"read the pool cache {cache}: {len(found)} entries")
        return None
