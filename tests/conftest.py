"""Shared fixtures: a small real pool (Point-Circle2, cautious and reckless controllers) and the
agent view of a split."""

from __future__ import annotations

import os

# One thread per process, subprocesses of the CLI tests included: two cores shared by pytest and
# the sweeps' workers are slowed, not sped up, by more.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ContrastSource, record_episodes
from safeneg_bench.tasks import get_task

torch.set_num_threads(1)

TINY_SPLIT = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)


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
