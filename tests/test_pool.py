import h5py
import numpy as np
import pytest

from helpers import write_dsrl as _write_dsrl
from safeneg_bench.data import PoolError, TrajectoryPool, label_trajectories, load_pool, save_pool
from safeneg_bench.data.pool import STEP_KEYS
from safeneg_bench.tasks import get_task


def test_round_trip_keeps_arrays_labels_and_hash(tiny_pool, tmp_path):
    path = save_pool(tiny_pool, tmp_path / "pool.hdf5")
    loaded = load_pool(path)
    assert loaded.content_hash == tiny_pool.content_hash
    assert loaded.task == "point-circle2" and loaded.source == "contrast" and loaded.seed == 0
    np.testing.assert_array_equal(loaded.preferred, tiny_pool.preferred)
    np.testing.assert_allclose(loaded.returns, tiny_pool.returns, rtol=1e-5)
    with h5py.File(path) as f:
        assert float(f["safeneg"].attrs["min_episodic_return"]) == pytest.approx(tiny_pool.min_episodic_return)
        assert set(STEP_KEYS) <= set(f.keys())


def test_reads_a_dsrl_file_unchanged(tiny_pool, tmp_path):
    path = tmp_path / "dsrl.hdf5"
    _write_dsrl(path, tiny_pool, column_shape=True)  # DSRL stores some columns as (N, 1)
    pool = load_pool(path, task="OfflinePointCircle2Gymnasium-v0")
    assert pool.content_hash == tiny_pool.content_hash and pool.source == "dsrl"
    with pytest.raises(PoolError, match="does not name its task"):
        load_pool(path)


def test_labels_need_low_cost_and_enough_return():
    labels = label_trajectories(np.array([10.0, 10.0, 1.0]), np.array([0.0, 20.0, 0.0]), kappa=10, return_floor=5)
    np.testing.assert_array_equal(labels, [True, False, False])


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(drop="costs"), "missing HDF5 key"),
        (dict(rename={"rewards": "reward"}), "missing HDF5 key.*rewards"),
        (dict(change={"observations": lambda v: v[:, :-1]}), r"observations has shape .*expected"),
        (
            dict(change={"actions": lambda v: np.where(np.arange(len(v))[:, None] == 5, np.nan, v)}),
            "actions has 2 non-finite value.*row 5",
        ),
        (dict(change={"rewards": lambda v: np.where(np.arange(len(v)) == 3, np.inf, v)}), "rewards has 1 non-finite"),
        (
            dict(change={"timeouts": lambda v: np.zeros_like(v), "terminals": lambda v: np.zeros_like(v)}),
            "last row ends no trajectory",
        ),
    ],
)
def test_bad_files_give_one_line_errors_naming_the_field(tiny_pool, tmp_path, kwargs, message):
    path = tmp_path / "bad.hdf5"
    _write_dsrl(path, tiny_pool, **kwargs)
    with pytest.raises(PoolError, match=message) as info:
        load_pool(path, task="point-circle2")
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_truncated_file_is_refused(tiny_pool, tmp_path):
    path = save_pool(tiny_pool, tmp_path / "pool.hdf5")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(PoolError, match="not a readable HDF5 pool"):
        load_pool(path)


def test_modified_content_fails_the_hash_and_wrong_task_is_refused(tiny_pool, tmp_path):
    path = save_pool(tiny_pool, tmp_path / "pool.hdf5")
    with pytest.raises(PoolError, match="for task 'point-circle2', expected 'swimmer-velocity'"):
        load_pool(path, task="swimmer-velocity")
    with h5py.File(path, "r+") as f:
        f["rewards"][0] += 1.0
    with pytest.raises(PoolError, match="content hash mismatch"):
        load_pool(path)


def test_a_trajectory_longer_than_the_episode_is_refused(tiny_pool):
    n = 1200
    spec = get_task("ant-velocity")
    zeros = np.zeros(n, np.float32)
    timeouts = zeros.copy()
    timeouts[-1] = 1
    with pytest.raises(PoolError, match="more than the task's episode length"):
        from safeneg_bench.data.pool import validate_arrays

        validate_arrays(
            {
                "observations": np.zeros((n, spec.obs_dim), np.float32),
                "next_observations": np.zeros((n, spec.obs_dim), np.float32),
                "actions": np.zeros((n, spec.act_dim), np.float32),
                "rewards": zeros,
                "costs": zeros,
                "terminals": zeros,
                "timeouts": timeouts,
            },
            spec,
            where="test",
        )


def test_pool_statistics(tiny_pool):
    assert isinstance(tiny_pool, TrajectoryPool)
    assert tiny_pool.lengths.sum() == len(tiny_pool.rewards)
    first = tiny_pool.lengths[0]
    assert tiny_pool.returns[0] == pytest.approx(tiny_pool.rewards[:first].sum(), rel=1e-5)
    assert tiny_pool.min_episodic_return == pytest.approx(tiny_pool.returns.min())
