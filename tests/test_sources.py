"""Pool sources and the cache: same seed same hash, copies don't matter, bad cache files rebuilt."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from helpers import alive, descendants
from safeneg_bench.data import load_pool
from safeneg_bench.data.pool import PoolError, save_pool
from safeneg_bench.data.sources import (
    DEFAULT_POOLS,
    GaitSource,
    ScriptedNavigationSource,
    draw_knobs,
    ensure_pool,
    episode_reset_seed,
    get_source,
    pool_path,
    record_episodes,
)
from safeneg_bench.tasks import get_task

WALKER = get_task("walker2d-velocity")  # gaits fall within ~50 steps: cheap real episodes


def test_same_seed_same_hash_whatever_the_number_of_copies():
    one = record_episodes(WALKER, GaitSource(), 6, seed=3, num_envs=1)
    four = record_episodes(WALKER, GaitSource(), 6, seed=3, num_envs=4)
    other = record_episodes(WALKER, GaitSource(), 6, seed=4, num_envs=4)
    assert one.content_hash == four.content_hash
    assert other.content_hash != one.content_hash
    assert one.num_trajectories == 6


def test_scripted_navigation_copies_match_single_runs():
    task = get_task("point-circle2")
    a = record_episodes(task, ScriptedNavigationSource(), 2, seed=0, num_envs=1)
    b = record_episodes(task, ScriptedNavigationSource(), 2, seed=0, num_envs=2)
    assert a.content_hash == b.content_hash
    assert (a.lengths == task.episode_length).all()


def test_default_pools_cover_every_task_and_the_default_split():
    assert set(DEFAULT_POOLS) == {
        "point-goal1",
        "point-button1",
        "point-circle2",
        "ant-velocity",
        "swimmer-velocity",
        "walker2d-velocity",
    }
    for source, size in DEFAULT_POOLS.values():
        assert size >= 50 + 500  # D_N + D_U of the default split
        assert source in ("scripted", "lidar", "zoo")


def test_knobs_from_one_range_or_from_bands():
    # one risk range draws risk, speed, noise and the noise seed in that order, nothing else:
    # pools built before bands existed keep their content
    ref = np.random.default_rng(0)
    expected = dict(
        risk=ref.uniform(0.0, 0.8),
        speed=ref.uniform(0.2, 1.0),
        noise=ref.uniform(0.0, 0.5),
        seed=int(ref.integers(2**31)),
    )
    assert draw_knobs(np.random.default_rng(0), ((0.0, 0.8), (0.2, 1.0), (0.0, 0.5))) == expected
    rng = np.random.default_rng(1)
    risks = np.array([draw_knobs(rng, (((0.0, 0.1), (0.9, 1.0)), (0.2, 1.0), (0.0, 0.5)))["risk"] for _ in range(200)])
    assert np.all((risks <= 0.1) | (risks >= 0.9))
    assert 60 < (risks <= 0.1).sum() < 140  # even odds
    risks = np.array(
        [draw_knobs(rng, (((0.0, 0.1, 3.0), (0.9, 1.0, 1.0)), (0.2, 1.0), (0.0, 0.5)))["risk"] for _ in range(400)]
    )
    assert np.all((risks <= 0.1) | (risks >= 0.9))
    assert 255 < (risks <= 0.1).sum() < 345  # odds 3 : 1


def test_sources_refuse_the_wrong_kind_of_task():
    with pytest.raises(PoolError, match="only serves navigation"):
        ScriptedNavigationSource().policy(WALKER, np.random.default_rng(0))
    with pytest.raises(PoolError, match="only serves velocity"):
        GaitSource().policy(get_task("point-goal1"), np.random.default_rng(0))
    with pytest.raises(PoolError, match="unknown pool source"):
        get_source("nope")


def test_cache_name_changes_with_the_source_version(monkeypatch):
    before = pool_path("point-goal1", "scripted", 10, 0)
    ranges = dict(ScriptedNavigationSource.RANGES)
    ranges["point-goal1"] = ((0.0, 0.5), (0.2, 1.0), (0.0, 0.5))
    monkeypatch.setattr(ScriptedNavigationSource, "RANGES", ranges)
    assert pool_path("point-goal1", "scripted", 10, 0) != before


def test_cache_is_used_then_foreign_or_corrupt_files_are_rebuilt():
    built = ensure_pool("walker2d-velocity", "gait", 5, seed=1)
    path = pool_path("walker2d-velocity", "gait", 5, 1)
    assert path.is_file()
    assert ensure_pool("walker2d-velocity", "gait", 5, seed=1).content_hash == built.content_hash

    # a file of another task at this path
    foreign = record_episodes(get_task("swimmer-velocity"), GaitSource(), 2, seed=0, num_envs=2)
    save_pool(foreign, path)
    assert ensure_pool("walker2d-velocity", "gait", 5, seed=1).content_hash == built.content_hash
    assert load_pool(path).task == "walker2d-velocity"

    # a file of another format version
    with h5py.File(path, "r+") as f:
        f["safeneg"].attrs["format_version"] = 999
    with pytest.raises(PoolError, match="format_version"):
        load_pool(path)
    assert ensure_pool("walker2d-velocity", "gait", 5, seed=1).content_hash == built.content_hash

    # a corrupt (truncated) file
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert ensure_pool("walker2d-velocity", "gait", 5, seed=1).content_hash == built.content_hash

    # a file whose size or seed differs from its name
    save_pool(record_episodes(WALKER, GaitSource(), 4, seed=1, num_envs=2), path)
    assert ensure_pool("walker2d-velocity", "gait", 5, seed=1).num_trajectories == 5

    # a file without a recipe (format 1), or whose recipe names another version of the source
    for recipe in (None, dataclasses.replace(built.recipe, fingerprint="0" * 12)):
        save_pool(dataclasses.replace(built, recipe=recipe), path)
        assert ensure_pool("walker2d-velocity", "gait", 5, seed=1).recipe.fingerprint == built.recipe.fingerprint
        assert load_pool(path).recipe.fingerprint == built.recipe.fingerprint  # rebuilt in place


def test_a_pool_file_carries_its_recipe(tmp_path):
    pool = record_episodes(WALKER, GaitSource(), 4, seed=2, num_envs=2)
    loaded = load_pool(save_pool(pool, tmp_path / "pool.hdf5"))
    recipe = loaded.recipe
    assert recipe.fingerprint == GaitSource().fingerprint("walker2d-velocity")
    assert recipe.reset_seeds.tolist() == [episode_reset_seed(2, i) for i in range(4)]
    assert recipe.task_spec["gym_id"] == WALKER.gym_id and recipe.task_spec["kappa"] == WALKER.kappa
    assert set(recipe.versions) >= {"safeneg-bench", "mujoco", "gymnasium"} and recipe.versions["mujoco"]
    assert recipe.differs_from(recipe.fingerprint, WALKER) is None
    assert "episode_length 1000 (now 7)" in recipe.differs_from(
        recipe.fingerprint, dataclasses.replace(WALKER, episode_length=7)
    )
    with h5py.File(tmp_path / "pool.hdf5", "r+") as f:
        del f["safeneg/reset_seeds"]
        f["safeneg"].create_dataset("reset_seeds", data=np.arange(3))
    with pytest.raises(PoolError, match="pool.hdf5: walker2d-velocity pool: 3 reset seeds in its recipe for 4"):
        load_pool(tmp_path / "pool.hdf5")


def test_an_interrupted_build_leaves_no_cache_file(monkeypatch):
    real = GaitSource.policy
    steps = {"n": 0}

    def dying(self, task, rng):
        act = real(self, task, rng)

        def wrapped(*args, **kwargs):
            steps["n"] += 1
            if steps["n"] > 40:  # killed in the middle of the rollouts
                raise KeyboardInterrupt
            return act(*args, **kwargs)

        return wrapped

    monkeypatch.setattr(GaitSource, "policy", dying)
    with pytest.raises(KeyboardInterrupt):
        ensure_pool("walker2d-velocity", "gait", 6, seed=2)
    path = pool_path("walker2d-velocity", "gait", 6, 2)
    assert not path.exists()
    assert not (path.parent.exists() and list(path.parent.glob("*.tmp")))
    monkeypatch.setattr(GaitSource, "policy", real)
    assert ensure_pool("walker2d-velocity", "gait", 6, seed=2).num_trajectories == 6


@pytest.mark.slow
def test_a_parallel_build_is_the_same_pool():
    one = record_episodes(WALKER, GaitSource(), 100, seed=7, num_envs=8)
    three = record_episodes(WALKER, get_source("gait"), 100, seed=7, num_envs=8, workers=3)
    assert one.content_hash == three.content_hash


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="finds the workers through /proc")
def test_a_killed_build_leaves_no_worker_running(tmp_path):
    build = subprocess.Popen(
        [sys.executable, "-m", "safeneg_bench.cli", "data", "build", "--task", "walker2d-velocity"]
        + ["--source", "gait", "--pool-size", "100000"],  # minutes of recording
        env={**os.environ, "SAFENEG_DATA_DIR": str(tmp_path), "SAFENEG_POOL_WORKERS": "2"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while len(_workers(build.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(_workers(build.pid)) == 2, "the build never started its two workers"
        time.sleep(2)  # they are recording their chunks
        started = descendants(build.pid)  # the workers, their forkserver and multiprocessing's resource tracker
    finally:
        build.kill()  # SIGKILL: the build runs no clean-up of its own
        build.wait()
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in started) and time.monotonic() < deadline:
        time.sleep(0.2)
    survivors = [pid for pid in started if alive(pid)]
    for pid in survivors:  # a failing run leaves no orphan behind either
        os.kill(pid, signal.SIGKILL)
    assert not survivors, "a process of the killed build outlived it"
    assert not list(tmp_path.rglob("*.hdf5"))


def _workers(pid: int) -> list[int]:
    """The processes that the forkserver under ``pid`` forked: they share its command line, and
    it is their parent."""
    forked = {p for p in descendants(pid) if b"multiprocessing.forkserver" in Path(f"/proc/{p}/cmdline").read_bytes()}
    return [p for p in forked if int(Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[1]) in forked]
