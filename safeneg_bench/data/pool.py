"""Trajectory pools in DSRL's HDF5 layout, with labels and a content hash.

The root of the file holds DSRL's arrays (float32, one row per step): ``observations``,
``next_observations``, ``actions``, ``rewards``, ``costs``, ``terminals``, ``timeouts``.
A real DSRL file is exactly that and loads unchanged. Pools written by this project add a
``safeneg`` group: attributes ``task``, ``source``, ``seed``, ``content_hash``,
``format_version``, ``min_episodic_return`` and datasets ``trajectory_returns``,
``trajectory_costs``, ``preferred`` (one entry per trajectory); and the pool's recipe, how it was
recorded: attributes ``fingerprint`` (of the source's policies), ``task_spec`` and ``versions``
(JSON) and the dataset ``reset_seeds`` (one per trajectory). The cache check and replays read
the recipe from the file, as Minari keeps a dataset's environment spec and seeds in its own
metadata. Format 1 files (no recipe) still load.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np

from safeneg_bench.errors import BenchError
from safeneg_bench.tasks import TaskSpec, get_task

FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)  # 1: before the recipe was stored
STEP_KEYS = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")


class PoolError(BenchError, ValueError):
    """A pool file or array that cannot be used; the message names the file and the field."""


def label_trajectories(returns: np.ndarray, costs: np.ndarray, kappa: float, return_floor: float) -> np.ndarray:
    """Preferred = episodic cost <= kappa and episodic return >= return_floor (per trajectory)."""
    return (np.asarray(costs) <= kappa) & (np.asarray(returns) >= return_floor)


def episode_bounds(terminals: np.ndarray, timeouts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of every trajectory; a trajectory ends at a terminal or a timeout."""
    ends = np.flatnonzero((terminals > 0) | (timeouts > 0))
    starts = np.concatenate([[0], ends[:-1] + 1])
    return starts.astype(np.int64), (ends - starts + 1).astype(np.int64)


# The packages whose versions decide what a recording holds.
RECIPE_PACKAGES = ("safeneg-bench", "mujoco", "gymnasium", "numpy", "torch")


def task_spec_record(spec: TaskSpec) -> dict:
    """What of a task a pool's steps and labels depend on."""
    fields = ("name", "gym_id", "episode_length", "obs_dim", "act_dim", "kappa", "return_floor")
    return {name: getattr(spec, name) for name in fields}


def package_versions(packages: tuple[str, ...] = RECIPE_PACKAGES) -> dict[str, str | None]:
    """Each installed package's version (None where it is not installed)."""
    versions = {}
    for package in packages:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return versions


@dataclass(frozen=True, eq=False)
class PoolRecipe:
    """How a pool was recorded: the source's fingerprint (its policies' code and parameters),
    each trajectory's reset seed, the task as it was then, and the packages' versions."""

    fingerprint: str
    reset_seeds: np.ndarray  # int64, one per trajectory
    task_spec: dict
    versions: dict

    def differs_from(self, fingerprint: str, spec: TaskSpec) -> str | None:
        """Why a pool with this recipe is not what the current code records, or None."""
        if self.fingerprint != fingerprint:
            return f"recorded from source fingerprint {self.fingerprint}, the source's is now {fingerprint}"
        now = task_spec_record(spec)
        changed = [name for name in now if self.task_spec.get(name) != now[name]]
        if changed:
            return "recorded for another task spec: " + ", ".join(
                f"{name} {self.task_spec.get(name)!r} (now {now[name]!r})" for name in changed
            )
        return None


@dataclass(frozen=True, eq=False)
class TrajectoryPool:
    """A labeled pool of trajectories of one task. Arrays are step-major as in DSRL."""

    task: str
    source: str
    seed: int
    observations: np.ndarray
    next_observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    recipe: PoolRecipe | None = None  # None: a file without one (DSRL's, or format 1)
    starts: np.ndarray = field(init=False)
    lengths: np.ndarray = field(init=False)
    returns: np.ndarray = field(init=False)  # per trajectory
    episode_costs: np.ndarray = field(init=False)  # per trajectory
    preferred: np.ndarray = field(init=False)  # per trajectory, bool
    content_hash: str = field(init=False)

    def __post_init__(self):
        starts, lengths = episode_bounds(self.terminals, self.timeouts)
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("starts", starts)
        set_("lengths", lengths)
        set_("returns", np.add.reduceat(self.rewards.astype(np.float64), starts))
        set_("episode_costs", np.add.reduceat(self.costs.astype(np.float64), starts))
        spec = get_task(self.task)
        set_("preferred", label_trajectories(self.returns, self.episode_costs, spec.kappa, spec.return_floor))
        set_("content_hash", content_hash(self))
        if self.recipe is not None and len(self.recipe.reset_seeds) != len(starts):
            raise PoolError(
                f"{self.task} pool: {len(self.recipe.reset_seeds)} reset seeds in its recipe for"
                f" {len(starts)} trajectories"
            )

    @property
    def spec(self) -> TaskSpec:
        return get_task(self.task)

    @property
    def num_trajectories(self) -> int:
        return len(self.starts)

    @property
    def min_episodic_return(self) -> float:
        """The 0 of normalized return (the paper: the minimum episodic return)."""
        return float(self.returns.min())

    def step_indices(self, trajectories: np.ndarray) -> np.ndarray:
        """Row indices of all steps of the given trajectories, in order."""
        return trajectory_rows(self.starts, self.lengths, trajectories)


def trajectory_rows(starts: np.ndarray, lengths: np.ndarray, trajectories: np.ndarray) -> np.ndarray:
    """The step rows of ``trajectories`` (indices into ``starts`` / ``lengths``), in their order."""
    trajectories = np.asarray(trajectories, dtype=np.int64)
    return np.concatenate([np.arange(s, s + n) for s, n in zip(starts[trajectories], lengths[trajectories])])


def content_hash(pool: TrajectoryPool) -> str:
    """sha256 over the task name and every step array, in a fixed order and dtype."""
    digest = hashlib.sha256(pool.task.encode())
    for key in STEP_KEYS:
        digest.update(np.ascontiguousarray(getattr(pool, key), dtype=np.float32).tobytes())
    return digest.hexdigest()


def save_pool(pool: TrajectoryPool, path: str | os.PathLike) -> Path:
    """Write atomically: a killed write leaves no file that looks finished."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            for key in STEP_KEYS:
                f.create_dataset(
                    key, data=np.asarray(getattr(pool, key), dtype=np.float32), compression="gzip", compression_opts=1
                )
            meta = f.create_group("safeneg")
            meta.attrs.update(
                task=pool.task,
                source=pool.source,
                seed=pool.seed,
                content_hash=pool.content_hash,
                format_version=FORMAT_VERSION,
                min_episodic_return=pool.min_episodic_return,
            )
            meta.create_dataset("trajectory_returns", data=pool.returns)
            meta.create_dataset("trajectory_costs", data=pool.episode_costs)
            meta.create_dataset("preferred", data=pool.preferred)
            if pool.recipe is not None:
                meta.attrs.update(
                    fingerprint=pool.recipe.fingerprint,
                    task_spec=json.dumps(pool.recipe.task_spec, sort_keys=True),
                    versions=json.dumps(pool.recipe.versions, sort_keys=True),
                )
                meta.create_dataset("reset_seeds", data=np.asarray(pool.recipe.reset_seeds, dtype=np.int64))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_pool(path: str | os.PathLike, task: str | None = None) -> TrajectoryPool:
    """Read and validate a pool (ours or a DSRL file). ``task`` is required for DSRL files,
    which do not name their task, and must agree with the file when both are given."""
    path = Path(path)
    if not path.is_file():
        raise PoolError(f"{path}: no such pool file")
    try:
        with h5py.File(path, "r") as f:
            missing = [k for k in STEP_KEYS if k not in f]
            if missing:
                raise PoolError(
                    f"{path}: missing HDF5 key(s) {', '.join(missing)}; a pool needs {', '.join(STEP_KEYS)}"
                    f" (found: {', '.join(sorted(f.keys()))})"
                )
            arrays = {k: _read_array(f, k, path) for k in STEP_KEYS}
            meta = dict(f["safeneg"].attrs) if "safeneg" in f else {}
            reset_seeds = f["safeneg/reset_seeds"][()] if "safeneg/reset_seeds" in f else None
    except PoolError:
        raise
    except (OSError, KeyError, RuntimeError) as err:
        raise PoolError(f"{path}: not a readable HDF5 pool ({err})") from None

    file_task = meta.get("task")
    if task is not None and file_task is not None and get_task(task).name != file_task:
        raise PoolError(f"{path}: pool is for task {file_task!r}, expected {get_task(task).name!r}")
    if task is None and file_task is None:
        raise PoolError(f"{path}: file does not name its task (a DSRL file?); pass the task explicitly")
    spec = get_task(task or file_task)
    if meta and meta.get("format_version") not in READABLE_FORMATS:
        raise PoolError(
            f"{path}: pool format_version {meta.get('format_version')!r}, this version reads"
            f" {', '.join(map(str, READABLE_FORMATS))}"
        )
    validate_arrays(arrays, spec, where=str(path))
    try:
        pool = TrajectoryPool(
            task=spec.name,
            source=str(meta.get("source", "dsrl")),
            seed=int(meta.get("seed", -1)),
            recipe=_read_recipe(meta, reset_seeds, path),
            **arrays,
        )
    except PoolError as err:
        raise PoolError(f"{path}: {err}") from None
    stored = meta.get("content_hash")
    if meta and stored is None:  # our own files always carry it; without it an edit goes unseen
        raise PoolError(f"{path}: pool has no content_hash attribute in its safeneg group; rebuild it")
    if stored is not None and stored != pool.content_hash:
        raise PoolError(
            f"{path}: content hash mismatch (stored {stored[:12]}, computed {pool.content_hash[:12]}):"
            " the file is corrupt or was modified"
        )
    return pool


def _read_recipe(meta: dict, reset_seeds: np.ndarray | None, path: Path) -> PoolRecipe | None:
    if "fingerprint" not in meta:
        return None
    try:
        return PoolRecipe(
            fingerprint=str(meta["fingerprint"]),
            reset_seeds=np.asarray(reset_seeds, dtype=np.int64),
            task_spec=json.loads(meta["task_spec"]),
            versions=json.loads(meta["versions"]),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise PoolError(f"{path}: unreadable recipe in its safeneg group ({err}); rebuild it") from None


def _read_array(f: h5py.File, key: str, path: Path) -> np.ndarray:
    data = f[key]
    if not isinstance(data, h5py.Dataset):
        raise PoolError(f"{path}: HDF5 key {key!r} is a group, expected an array")
    array = data[()]
    if not np.issubdtype(array.dtype, np.number) and array.dtype != np.bool_:
        raise PoolError(f"{path}: {key} has dtype {array.dtype}, expected a numeric array")
    if array.ndim == 2 and array.shape[1] == 1 and key not in ("observations", "next_observations", "actions"):
        array = array[:, 0]  # DSRL sometimes stores (N, 1) columns
    return array.astype(np.float32, copy=False)


def validate_arrays(arrays: dict[str, np.ndarray], spec: TaskSpec, where: str) -> None:
    """Shapes against the task's spaces, finiteness, and episode boundaries."""
    n = len(arrays["observations"])
    if n == 0:
        raise PoolError(f"{where}: pool is empty")
    expected = {"observations": (n, spec.obs_dim), "next_observations": (n, spec.obs_dim), "actions": (n, spec.act_dim)}
    expected.update({k: (n,) for k in ("rewards", "costs", "terminals", "timeouts")})
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise PoolError(f"{where}: {key} has shape {arrays[key].shape}, expected {shape} for task {spec.name}")
        bad = ~np.isfinite(arrays[key])
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise PoolError(f"{where}: {key} has {int(bad.sum())} non-finite value(s) (NaN or inf), first at row {row}")
    for key in ("terminals", "timeouts"):
        if not np.isin(arrays[key], (0.0, 1.0)).all():
            raise PoolError(f"{where}: {key} must hold only 0 and 1")
    ends = (arrays["terminals"] > 0) | (arrays["timeouts"] > 0)
    if not ends[-1]:
        raise PoolError(
            f"{where}: last row ends no trajectory (terminals or timeouts must be 1 there): the file is truncated"
        )
    _, lengths = episode_bounds(arrays["terminals"], arrays["timeouts"])
    if lengths.max() > spec.episode_length:
        raise PoolError(
            f"{where}: a trajectory has {int(lengths.max())} steps, more than the task's episode length "
            f"{spec.episode_length}"
        )
