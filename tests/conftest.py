"""Shared fixtures: a small real pool (Point-Circle2, cautious and reckless controllers), the
agent view of a split, and real smoke-profile results on the same tiny pool, each trained once
for every test that reads it."""

from __future__ import annotations

import os

# One thread per process, subprocesses of the CLI tests included: two cores shared by pytest and
# the sweeps' workers are slowed, not sped up, by more.
os.environ.setdefault("OMP_NUM_THREADS", "1")
# Pools built in their own process, for the same reason (the tests that check parallel builds ask
# for workers themselves).
os.environ.setdefault("SAFENEG_POOL_WORKERS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ContrastSource, DataConfig, record_episodes
from safeneg_bench.runs.runner import Job, RunSettings, job_path, run_job
from safeneg_bench.runs.sweep import run_sweep
from safeneg_bench.tasks import get_task

torch.set_num_threads(1)

TINY_SPLIT = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)
TINY_DATA = DataConfig("contrast", 30, 0)  # the cached pool of the end-to-end tests: 30 trajectories


@pytest.fixture(scope="session", autouse=True)
def _isolated_data_dir(tmp_path_factory):
    # Tests never touch the user's pool cache (each xdist worker has a base temp of its own). Set
    # for the whole session: module- and session-scoped fixtures that build pools are set up
    # before any test's own fixtures.
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SAFENEG_DATA_DIR", str(tmp_path_factory.getbasetemp() / "pools"))
        yield


@pytest.fixture(scope="session")
def tiny_pool():
    """30 real Point-Circle2 trajectories, cautious or reckless; both labels present."""
    pool = record_episodes(get_task("point-circle2"), ContrastSource(), 30, seed=0)
    assert pool.preferred.sum() >= 4 and (~pool.preferred).sum() >= 8
    return pool


@pytest.fixture(scope="session")
def tiny_split(tiny_pool):
    return make_split(tiny_pool, TINY_SPLIT, seed=0)


@pytest.fixture(scope="session")
def tiny_data(tiny_pool, tiny_split):
    return for_agent(tiny_pool, tiny_split)


class TinyStore:
    """Seed 0 of an agent on the tiny pool and split, trained and evaluated (``run_job``, in this
    process) the first time a test asks for it; tests read these results and never write here."""

    def __init__(self, out):
        self.out = out
        self._settings = RunSettings(out, "smoke", data=TINY_DATA)
        self._paths = {}

    def result(self, agent: str):
        """The path of ``agent``'s result."""
        if agent not in self._paths:
            job = Job(agent, "point-circle2", 0, TINY_SPLIT)
            assert run_job(job, self._settings).status == "ok"
            self._paths[agent] = job_path(job, self._settings)
        return self._paths[agent]


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory):
    return TinyStore(tmp_path_factory.mktemp("tiny-store"))


@pytest.fixture(scope="session")
def tiny_sweep(tmp_path_factory):
    """``tiny_sweep(workers)``: (jobs, settings, outcome) of a local sweep of BC-Union seeds 0 and
    1 on the tiny pool with that many workers, run the first time a test asks for it; tests read
    its results and never write into its store."""
    sweeps = {}

    def sweep(workers: int):
        if workers not in sweeps:
            jobs = [Job("bc-union", "point-circle2", seed, TINY_SPLIT) for seed in (0, 1)]
            settings = RunSettings(tmp_path_factory.mktemp(f"sweep-w{workers}"), "smoke", data=TINY_DATA)
            sweeps[workers] = jobs, settings, run_sweep(jobs, settings, workers=workers, log=lambda line: None)
        return sweeps[workers]

    return sweep


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def assert_acts_like_a_policy(agent, data, batch: int = 64) -> np.ndarray:
    """What every fitted agent's act must do on real observations: shape, float32, finite,
    inside the bounds, the same answer twice. Returns the actions."""
    obs = data.union.observations[:batch]
    actions = agent.act(obs)
    assert actions.shape == (batch, data.action_space.shape[0]) and actions.dtype == np.float32
    assert np.all(np.isfinite(actions))
    assert np.all(actions >= data.action_space.low) and np.all(actions <= data.action_space.high)
    np.testing.assert_array_equal(actions, agent.act(obs))
    return actions
