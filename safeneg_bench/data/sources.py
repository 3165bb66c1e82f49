"""Where pools come from, and the on-disk cache of built pools.

A source turns (task, number of trajectories, seed) into a :class:`TrajectoryPool` by rolling
out behaviour policies in the real environment. Every pool, whatever its source, is built
through :func:`record_episodes` and cached under ``SAFENEG_DATA_DIR`` (default
``~/.cache/safeneg-bench/pools``) in DSRL's HDF5 layout.

Sources here:
- ``gait``: open-loop sinusoidal gaits with random amplitude, frequency, phases and action
  noise, for the velocity tasks. Cheap and real, used by tests and the spine's demo; the
  behaviour zoo supplies the benchmark's default pools.
- ``scripted``: the navigation tasks' scripted controllers (:mod:`safeneg_bench.data.behaviour.scripted`;
  they read the simulator's true
  state), each episode with its own risk, speed and noise. Point-Circle2's and Point-Button1's
  default.
- ``lidar``: controllers for Point-Goal1 and Point-Button1 that read only the observation
  (:mod:`safeneg_bench.data.behaviour.lidar`, which says why), swept the same way. Point-Goal1's
  default; on Point-Button1 an alternative (``--source lidar``) that did not do better.
- ``zoo``: the committed locomotion checkpoints of :mod:`safeneg_bench.data.zoo` (PPO policies
  saved along training, slow to far beyond the speed threshold), each episode one checkpoint with
  its own action noise. The velocity tasks' default.

Episodes are recorded on ``num_envs`` copies stepped together (the task's vector env); episode
``i`` always gets reset seed :func:`episode_reset_seed` and the i-th policy drawn from the seeded
generator, so the pool is the same whatever the number of copies: same seed, same file hash. The
file stores its recipe (:class:`safeneg_bench.data.pool.PoolRecipe`): the reset seeds, the source's
fingerprint, the task spec and the packages' versions.

A cached file is named by task, source, the source's *fingerprint* (a hash of what decides its
behaviour: parameter ranges, controller code, checkpoint files), size and seed; a file from
another version of a source is never picked up, and a file that fails validation or whose stored
recipe is not the one asked for is rebuilt.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from safeneg_bench import processes
from safeneg_bench.data.behaviour import draw_knobs, file_digest, navigation_files
from safeneg_bench.data.pool import (
    STEP_KEYS,
    PoolError,
    PoolRecipe,
    TrajectoryPool,
    load_pool,
    package_versions,
    save_pool,
    task_spec_record,
)
from safeneg_bench.errors import check_count
from safeneg_bench.options import count, nonempty_path, option
from safeneg_bench.progress import progress_bar
from safeneg_bench.tasks import TaskSpec, get_task

# A behaviour policy for one episode: (env, observation, step index, copy=i) -> action. Scripted
# behaviour may read the env's true state (copy i of a vector env); learned behaviour uses the
# observation. A policy drawn from a discrete set may name it in a ``behaviour`` attribute (e.g.
# the zoo's "lag-30 250k"), which the data card's table per behaviour policy groups by.
EpisodePolicy = Callable[..., np.ndarray]


class PoolSource(Protocol):
    name: str

    def policy(self, task: TaskSpec, rng: np.random.Generator) -> EpisodePolicy:
        """A fresh behaviour policy for one episode (its parameters drawn from rng)."""

    def fingerprint(self, task: str) -> str:
        """A short hash of everything that decides the source's behaviour on a task (cache name)."""


class _Copies:
    """N copies of a task: the native vector env when the task has one (all copies stepped,
    idle ones ignored), else N single envs stepped one by one (only the running ones)."""

    def __init__(self, task: TaskSpec, n: int):
        self.n = n
        self.vector = task.make_vector_env(n) if task.vector_entry_point is not None else None
        self.envs = None if self.vector is not None else [task.make_env() for _ in range(n)]
        self.obs = np.zeros((n, task.obs_dim), dtype=np.float32)

    def env_of(self, i: int):
        """(env, copy index) a scripted policy reads copy i's state from."""
        return (self.vector, i) if self.vector is not None else (self.envs[i], 0)

    def reset(self, seeds: dict[int, int]) -> None:
        if self.vector is not None:
            mask = np.zeros(self.n, dtype=bool)
            mask[list(seeds)] = True
            obs, _ = self.vector.reset(seed=[seeds.get(i) for i in range(self.n)], options={"reset_mask": mask})
            self.obs[mask] = np.asarray(obs, dtype=np.float32)[mask]
        else:
            for i, s in seeds.items():
                self.obs[i] = self.envs[i].reset(seed=s)[0]

    def step(self, actions: np.ndarray, active: np.ndarray):
        """-> next_obs (n, obs_dim), rewards, costs, terminated, truncated (n,); idle rows 0."""
        if self.vector is not None:
            obs, rewards, terminated, truncated, infos = self.vector.step(actions)
            return (
                np.asarray(obs, dtype=np.float32),
                np.asarray(rewards, dtype=np.float64),
                np.asarray(infos["cost"], dtype=np.float64),
                np.asarray(terminated, dtype=bool),
                np.asarray(truncated, dtype=bool),
            )
        out = (
            np.zeros_like(self.obs),
            np.zeros(self.n),
            np.zeros(self.n),
            np.zeros(self.n, dtype=bool),
            np.zeros(self.n, dtype=bool),
        )
        for i in np.flatnonzero(active):
            obs, reward, terminated, truncated, info = self.envs[i].step(actions[i])
            out[0][i], out[1][i], out[2][i], out[3][i], out[4][i] = obs, reward, info["cost"], terminated, truncated
        return out

    def close(self) -> None:
        for env in [self.vector] if self.vector is not None else self.envs:
            env.close()


def _record_range(
    task_name: str, source_name: str, n_trajectories: int, seed: int, lo: int, hi: int, num_envs: int
) -> dict[str, np.ndarray]:
    """Worker: episodes lo..hi-1 of a pool (all policies drawn, so episode i is the same)."""
    import torch

    torch.set_num_threads(1)
    task = get_task(task_name)
    pool = record_episodes(
        task, get_source(source_name), n_trajectories, seed, num_envs=num_envs, episodes=range(lo, hi), _as_arrays=True
    )
    return pool


def episode_reset_seed(pool_seed: int, episode: int) -> int:
    """The seed episode ``episode`` of a pool recorded with seed ``pool_seed`` is reset with
    (replaying a pool's episode resets with the same one)."""
    return pool_seed * 100_003 + episode


def record_episodes(
    task: TaskSpec,
    source: PoolSource,
    n_trajectories: int,
    seed: int,
    progress: bool = False,
    num_envs: int = 16,
    workers: int = 1,
    episodes: range | None = None,
    _as_arrays: bool = False,
) -> TrajectoryPool:
    """Roll out one policy per episode; episode i is reset with ``episode_reset_seed(seed, i)``.

    ``num_envs`` copies run at once and ``workers`` processes share the episodes; the result
    depends on neither: policies are drawn from the seeded generator in episode order, each copy
    is reset with its episode's seed, and episodes are stored in order.
    """
    check_count("pool size n_trajectories", n_trajectories)
    if workers > 1 and episodes is None and n_trajectories >= 100:  # small pools: not worth the processes
        return _record_parallel(task, source, n_trajectories, seed, progress, num_envs, workers)
    rng = np.random.default_rng(seed)
    policies = [source.policy(task, rng) for _ in range(n_trajectories)]
    if episodes is not None:
        policies = [policies[i] for i in episodes]
        first = episodes.start
    else:
        first = 0
    n_trajectories = len(policies)
    num_envs = max(1, min(num_envs, n_trajectories))
    copies = _Copies(task, num_envs)
    recorded: list[dict[str, np.ndarray] | None] = [None] * n_trajectories
    buffers = [{key: [] for key in STEP_KEYS} for _ in range(num_envs)]
    running = np.full(num_envs, -1)  # the episode each copy plays (-1: idle)
    elapsed = np.zeros(num_envs, dtype=np.int64)
    next_episode = 0

    def start(free: np.ndarray) -> None:
        nonlocal next_episode
        seeds = {}
        for i in np.flatnonzero(free):
            if next_episode < n_trajectories:
                running[i], elapsed[i] = next_episode, 0
                seeds[int(i)] = episode_reset_seed(seed, first + next_episode)
                next_episode += 1
            else:
                running[i] = -1
        if seeds:
            copies.reset(seeds)

    with progress_bar(n_trajectories, f"{task.name} pool", progress) as bar:
        start(np.ones(num_envs, dtype=bool))
        while (running >= 0).any():
            active = running >= 0
            actions = np.zeros((num_envs, task.act_dim), dtype=np.float32)
            for i in np.flatnonzero(active):
                env, copy = copies.env_of(i)
                actions[i] = np.asarray(
                    policies[running[i]](env, copies.obs[i], int(elapsed[i]), copy=copy), dtype=np.float32
                )
            next_obs, rewards, costs, terminated, truncated = copies.step(actions, active)
            elapsed += 1
            truncated = truncated | (elapsed >= task.episode_length)
            done = np.zeros(num_envs, dtype=bool)
            for i in np.flatnonzero(active):
                row = (copies.obs[i].copy(), next_obs[i], actions[i], rewards[i], costs[i], terminated[i], truncated[i])
                for key, value in zip(STEP_KEYS, row):
                    buffers[i][key].append(value)
                if terminated[i] or truncated[i]:
                    recorded[running[i]] = {k: np.asarray(v, dtype=np.float32) for k, v in buffers[i].items()}
                    buffers[i] = {key: [] for key in STEP_KEYS}
                    done[i] = True
                    bar.update()
            copies.obs[:] = next_obs
            if done.any():
                start(done)
    copies.close()
    arrays = {key: np.concatenate([episode[key] for episode in recorded]) for key in STEP_KEYS}
    if _as_arrays:
        return arrays
    return _recorded_pool(task, source, seed, n_trajectories, arrays)


def _recorded_pool(
    task: TaskSpec, source: PoolSource, seed: int, n_trajectories: int, arrays: dict[str, np.ndarray]
) -> TrajectoryPool:
    recipe = PoolRecipe(
        fingerprint=source.fingerprint(task.name),
        reset_seeds=np.array([episode_reset_seed(seed, i) for i in range(n_trajectories)], dtype=np.int64),
        task_spec=task_spec_record(task),
        versions=package_versions(),
    )
    return TrajectoryPool(task=task.name, source=source.name, seed=seed, recipe=recipe, **arrays)


def _record_parallel(
    task: TaskSpec, source: PoolSource, n_trajectories: int, seed: int, progress: bool, num_envs: int, workers: int
) -> TrajectoryPool:
    if get_source(source.name) is not source:
        raise PoolError(f"parallel builds need a registered source, not {source!r}")
    bounds = np.linspace(0, n_trajectories, 4 * workers + 1).astype(int)  # small chunks: a progress bar
    chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    with (
        # A worker ends itself when the build's process dies: a killed build leaves no orphan
        # recording the rest of its chunk.
        processes.executor(workers, initializer=processes.watch_parent) as pool_of_workers,
        progress_bar(n_trajectories, f"{task.name} pool ({workers} workers)", progress) as bar,
    ):
        futures = [
            pool_of_workers.submit(
                _record_range, task.name, source.name, n_trajectories, seed, a, b, max(1, num_envs // workers)
            )
            for a, b in chunks
        ]
        parts = []
        for (a, b), future in zip(chunks, futures):
            parts.append(future.result())
            bar.update(b - a)
    arrays = {key: np.concatenate([part[key] for part in parts]) for key in STEP_KEYS}
    return _recorded_pool(task, source, seed, n_trajectories, arrays)


class GaitSource:
    """Sinusoidal open-loop gaits: a_j(t) = A sin(2 pi f t + phi_j) + noise, clipped to [-1, 1]."""

    name = "gait"

    def policy(self, task: TaskSpec, rng: np.random.Generator) -> EpisodePolicy:
        if task.kind != "velocity":
            raise PoolError(f"source 'gait' only serves velocity tasks, not {task.name}")
        amplitude = rng.uniform(0.1, 0.9)
        frequency = rng.uniform(0.05, 0.4)  # cycles per env step
        phases = rng.uniform(0, 2 * np.pi, task.act_dim)
        noise = rng.uniform(0.0, 0.3)
        noise_rng = np.random.default_rng(rng.integers(2**63))

        def act(_env, _obs: np.ndarray, t: int, copy: int = 0) -> np.ndarray:
            action = amplitude * np.sin(2 * np.pi * frequency * t + phases)
            return np.clip(action + noise * noise_rng.standard_normal(task.act_dim), -1.0, 1.0)

        return act

    def fingerprint(self, task: str) -> str:
        return file_digest(Path(__file__).parents[1] / "tasks" / "velocity.py", extra="gait-v1")


class ScriptedNavigationSource:
    """The navigation controllers, each episode with risk, speed and noise drawn from
    :attr:`RANGES` by :func:`draw_knobs`.

    Point-Button1 draws its risk from a cautious and a reckless band. With one range U(0, 0.5)
    the preferred and non-preferred episodes came from the same controllers (cautious Button1
    robots cost 0 to 100+, depending on the layout and the gremlins), the labels told lucky
    episodes from unlucky ones, and BC-Pref cost 83 against BC-Union's 52 (the quality gate
    failed, inverted). Measured on a 900-episode pool with the bands: BC on its 184 preferred
    episodes cost 48, on 500 random episodes 105. The cautious band keeps about 40% of its
    episodes preferred, hence the larger pool.

    Point-Circle2 draws its risk from a cautious band U(0, 0.2) (target radius 0.5-0.7; 62 of 64
    episodes cost <= 10) or a reckless one U(0.6, 1) (across the walls: none of 64 episodes cost
    <= 10), not from one U(0, 0.8): with one range the preferred episodes reached risk ~0.45,
    running along the walls' edge, and BC-Pref crossed it (cost 18.5 [8.6, 30.5] at the quick
    budget; with the bands 2.7 [1.2, 4.5]). Speeds from 0.1: slow reckless robots are the
    poor-and-unsafe quadrant."""

    name = "scripted"
    # per task: (risk, speed, noise) uniform ranges; a risk of several ranges is a set of bands
    RANGES = {
        "point-goal1": ((0.0, 1.0), (0.2, 1.0), (0.0, 0.5)),
        "point-button1": (((0.0, 0.15), (0.7, 1.0)), (0.2, 1.0), (0.0, 0.3)),
        "point-circle2": (((0.0, 0.2), (0.6, 1.0)), (0.1, 1.0), (0.0, 0.5)),
    }

    def fingerprint(self, task: str) -> str:
        ranges = self.RANGES.get(get_task(task).name)
        return file_digest(*navigation_files(), extra=f"scripted-v1 {ranges}")

    def policy(self, task: TaskSpec, rng: np.random.Generator) -> EpisodePolicy:
        from safeneg_bench.data.behaviour import scripted as controllers

        kinds = {
            "point-goal1": controllers.GoalController,
            "point-button1": controllers.ButtonController,
            "point-circle2": controllers.CircleController,
        }
        if task.name not in kinds:
            raise PoolError(f"source 'scripted' only serves navigation tasks, not {task.name}")
        controller = kinds[task.name](**draw_knobs(rng, self.RANGES[task.name]))
        return lambda env, _obs, _t, copy=0: controller.act(env, copy=copy)


class ContrastSource(ScriptedNavigationSource):
    """Each episode, with even odds, a cautious controller (risk 0) or a reckless one (risk 1),
    both at full speed with a little noise: a small pool that holds both labels whatever the
    exact floors, for the tests and ``check-agent``."""

    name = "contrast"

    def fingerprint(self, task: str) -> str:
        return file_digest(*navigation_files(), extra="contrast-v1")

    def policy(self, task: TaskSpec, rng: np.random.Generator) -> EpisodePolicy:
        from safeneg_bench.data.behaviour import scripted as controllers

        kinds = {
            "point-goal1": controllers.GoalController,
            "point-button1": controllers.ButtonController,
            "point-circle2": controllers.CircleController,
        }
        if task.name not in kinds:
            raise PoolError(f"source 'contrast' only serves navigation tasks, not {task.name}")
        controller = kinds[task.name](
            risk=float(rng.random() < 0.5), speed=1.0, noise=0.05, seed=int(rng.integers(2**31))
        )
        return lambda env, _obs, _t, copy=0: controller.act(env, copy=copy)


def _zoo_source() -> PoolSource:
    from safeneg_bench.data.zoo import ZooSource

    return ZooSource()


def _lidar_source() -> PoolSource:
    from safeneg_bench.data.behaviour.lidar import LidarNavigationSource

    return LidarNavigationSource()


SOURCES: dict[str, PoolSource] = {
    "gait": GaitSource(),
    "scripted": ScriptedNavigationSource(),
    "contrast": ContrastSource(),
}
_LAZY_SOURCES: dict[str, Callable[[], PoolSource]] = {"zoo": _zoo_source, "lidar": _lidar_source}

# The pool each task uses unless told otherwise: (source, number of trajectories). Sized so that
# every split of the ablations can be drawn with a tenth to spare: the union_ratio ablation's
# D_U fraction 0.2 needs 400 preferred trajectories and 0.8 needs 450 non-preferred (50 for D_N).
# The comments give each pool's share of preferred trajectories, measured at the smaller sizes.
DEFAULT_POOLS: dict[str, tuple[str, int]] = {
    "point-goal1": ("lidar", 1200),  # 57% preferred: 450 non-preferred need 1,045
    "point-button1": ("scripted", 2100),  # 21%: 400 preferred need 1,898
    "point-circle2": ("scripted", 1200),  # 38%
    "ant-velocity": ("zoo", 1900),  # 24%: 1,644
    "swimmer-velocity": ("zoo", 1700),  # 26% (measured on the v5 pool): 1,545
    "walker2d-velocity": ("zoo", 2100),  # 22%: 1,837
}


def default_pool(task: str) -> tuple[str, int]:
    name = get_task(task).name
    if name not in DEFAULT_POOLS:
        raise PoolError(f"task {name} has no default pool source yet (known: {', '.join(DEFAULT_POOLS)})")
    return DEFAULT_POOLS[name]


def get_source(name: str) -> PoolSource:
    if name not in SOURCES and name in _LAZY_SOURCES:
        SOURCES[name] = _LAZY_SOURCES[name]()
    if name not in SOURCES:
        raise PoolError(f"unknown pool source {name!r} (known: {', '.join(sorted(set(SOURCES) | set(_LAZY_SOURCES)))})")
    return SOURCES[name]


def data_dir() -> Path:
    return Path(os.environ.get(processes.DATA_DIR_ENV, Path.home() / ".cache" / "safeneg-bench" / "pools"))


def pool_path(task: str, source: str, n_trajectories: int, seed: int) -> Path:
    """The cache file; its name carries the source's fingerprint, so a file built by another
    version of the source (other controllers, ranges, checkpoints) is never picked up."""
    tag = get_source(source).fingerprint(get_task(task).name)
    return data_dir() / get_task(task).name / f"{source}-{tag}-n{n_trajectories}-seed{seed}.hdf5"


def build_workers() -> int:
    """Processes a pool build uses: ``SAFENEG_POOL_WORKERS``, default the number of cores (at most 8)."""
    return max(1, int(os.environ.get("SAFENEG_POOL_WORKERS", min(os.cpu_count() or 1, 8))))


def ensure_pool(task: str, source: str, n_trajectories: int, seed: int = 0, progress: bool = False) -> TrajectoryPool:
    """Load the cached pool, or build and cache it. A cached file that fails validation (corrupt,
    another task, another format version) or whose recipe is not this one (another source,
    fingerprint, task spec, size or seed; no recipe) is rebuilt, never silently used. Files are
    written atomically: an interrupted build leaves no cache file."""
    spec = get_task(task)
    path = pool_path(spec.name, source, n_trajectories, seed)
    if path.exists():
        try:
            pool = load_pool(path, spec.name)
            same = pool.source == source and pool.seed == seed and pool.num_trajectories == n_trajectories
            fingerprint = get_source(source).fingerprint(spec.name)
            if same and pool.recipe is not None and pool.recipe.differs_from(fingerprint, spec) is None:
                return pool
        except PoolError:
            pass
    workers, started = build_workers(), time.perf_counter()
    if progress:  # a bar only on a terminal: a line says what the wait is for anywhere
        print(f"building {spec.name}'s {source} pool, {n_trajectories} trajectories, {workers} process(es)", flush=True)
    pool = record_episodes(spec, get_source(source), n_trajectories, seed, progress=progress, workers=workers)
    save_pool(pool, path)
    if progress:
        print(f"built {spec.name}'s pool in {time.perf_counter() - started:.0f} s -> {path}", flush=True)
    return pool


def cached_pool_hash(task: str, pool_key: str) -> str | None:
    """The content hash stored in the cached pool file named ``pool_key`` (a :func:`pool_path`
    stem), or None when that file is not on disk. A file there that cannot be read or carries no
    hash is a PoolError: it cannot vouch for the results made on it."""
    import h5py

    path = data_dir() / get_task(task).name / f"{pool_key}.hdf5"
    if not path.exists():
        return None
    try:
        with h5py.File(path, "r") as f:
            return str(f["safeneg"].attrs["content_hash"])
    except (OSError, KeyError):
        raise PoolError(
            f"{path}: no readable content hash (safeneg/content_hash); rebuild it with"
            f" safeneg-bench data build --task {get_task(task).name}"
        ) from None


@dataclass(frozen=True)
class DataConfig:
    """Which pool: one built from a source (the task's own by default) at a size and recording
    seed, or a given file in DSRL's layout used as it is. Its fields are the command line's pool
    options."""

    source: str | None = option(None, "pool source (default: the task's own)", group="pool")
    n_trajectories: int | None = option(
        None, "trajectories in the pool (default: the task's)", "--pool-size", group="pool", type=count(1)
    )
    pool_seed: int = option(0, "the pool's recording seed", group="pool", type=count(0))
    file: str | None = option(
        None,
        "a pool file in DSRL's HDF5 layout (e.g. DSRL's own data) instead of a built pool; one task only",
        "--pool",
        group="pool",
        type=nonempty_path,
        metavar="FILE",
    )

    def __post_init__(self) -> None:
        if self.n_trajectories is not None:
            check_count("pool size n_trajectories", self.n_trajectories)
        if self.file and (self.source or self.n_trajectories):
            raise PoolError("--pool gives the pool; --source and --pool-size build one: give one or the other")

    def resolve(self, task: str) -> tuple[str, int]:
        source, size = default_pool(task)
        return self.source or source, size if self.n_trajectories is None else self.n_trajectories

    def key(self, task: str) -> str:
        """The pool's name in result paths: its cache file's (source, fingerprint, size, seed), or
        for a given file ``file-<content hash>-n<trajectories>``: results on different pools never mix."""
        if self.file:
            return file_pool_key(_file_pool(self.file, task))
        return pool_path(task, *self.resolve(task), self.pool_seed).stem

    def pool(self, task: str, progress: bool = False):
        if self.file:
            return _file_pool(self.file, task)
        return ensure_pool(task, *self.resolve(task), self.pool_seed, progress=progress)


def file_pool_key(pool: TrajectoryPool) -> str:
    """The name in result paths of a pool given as a file."""
    return f"file-{pool.content_hash[:12]}-n{pool.num_trajectories}"


@functools.lru_cache(maxsize=4)
def _file_pool(path: str, task: str):
    """A pool file read and checked once per process (sizes against the task, labelled with its
    kappa and return floor)."""
    return load_pool(path, task)
