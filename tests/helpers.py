"""Test code shared by several test modules: results written by hand with known episodes."""

from __future__ import annotations

import zlib

import h5py
import numpy as np

from safeneg_bench.data import SplitConfig
from safeneg_bench.data.pool import STEP_KEYS
from safeneg_bench.runs.results import Dataset, Episode, Result, write_result
from safeneg_bench.tasks import get_task

POOL = "gait-test-n100-seed0"
EPISODES = 50  # the quick profile's


def make_result(agent: str, task: str, seed: int, split: SplitConfig = SplitConfig(), cost: float = 10.0,
                ret: float = 100.0, content_hash: str = "a" * 64, pool: str = POOL, profile: str = "quick",
                episodes: int = EPISODES, **changes) -> Result:
    """A finished result whose episodes scatter around ``ret`` and ``cost`` (stable across runs)."""
    rng = np.random.default_rng(zlib.crc32(f"{agent} {task} {seed} {split.key}".encode()))
    spec = get_task(task)
    played = tuple(Episode(10_000 * (seed + 1) + i, float(ret + rng.normal(0, 5)),
                           float(max(0.0, cost + rng.normal(0, 2))), 1000) for i in range(episodes))
    dataset = Dataset(pool, "gait", 100, 0, content_hash, 0.0, spec.max_episode_cost, spec.kappa, spec.return_floor,
                      {"non_preferred": split.n_neg, "union": split.n_union, "preferred": 0})
    values = dict(status="ok", agent=agent, agent_target=agent, task=task, seed=seed, profile=profile, split=split,
                  dataset=dataset, episodes=played, wall_time_s={"fit": 50.0, "evaluate": 10.0})
    return Result(**{**values, **changes})


def write_result_file(out, *args, **kwargs):
    """Write a :func:`make_result` at the path of its identity; return the path."""
    result = make_result(*args, **kwargs)
    path = result.identity(result.dataset.key).path(out)
    write_result(path, result)
    return path


def write_dsrl(path, pool, drop=None, rename=None, change=None, column_shape=False):
    """A file laid out as DSRL's: only the step arrays at the root."""
    with h5py.File(path, "w") as f:
        for key in STEP_KEYS:
            value = np.asarray(getattr(pool, key), dtype=np.float32)
            if change and key in change:
                value = change[key](value)
            if column_shape and value.ndim == 1:
                value = value[:, None]
            if key == drop:
                continue
            f.create_dataset(rename.get(key, key) if rename else key, data=value)
