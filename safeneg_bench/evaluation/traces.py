"""Traces: what an agent, or a pool's behaviour, did step by step, kept for pictures and videos.

:func:`record_traces` plays given episode seeds again with the same ``act`` as the evaluation
and records, every ``every`` steps, the robot's x-y position (navigation) or its speed against
the task's threshold (velocity), whether any step since the previous sample had a cost, and the
objects of the layout. The job's first :data:`TRACED_EPISODES` evaluation episodes are traced
right after the evaluation (:func:`trace_evaluation`) and saved beside the result as
``seed<N>.traces.npz``; the result names the file (its ``traces`` field).

Why a replay gives the evaluated episodes: a reset with an episode's seed fixes its layout and,
given the actions, every step; the actions are the agent's answer to the same observations.
``act`` sees the batch shape it saw in the evaluation (``batch`` rows, the traced episodes in the
rows they had there, the other rows padding), so batched kernels compute each row the same way.
Each trace keeps the return and cost it replayed with and the ones the result recorded;
:attr:`Trace.matches` says whether they agree (they do on the CPU with a deterministic ``act``).

:func:`replay_pool` does the same for a pool's trajectories (pools store observations only): it
redraws the pool's behaviour policies from the recipe stored in its file (each trajectory's reset
seed, the source's fingerprint; the i-th policy drawn from the pool's seeded generator, as
:func:`safeneg_bench.data.sources.record_episodes` drew it) and checks every replayed observation
against the stored one.
"""

from __future__ import annotations

import inspect
import json
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safeneg_bench.evaluation.rollout import Episode, check_actions, evaluate
from safeneg_bench.tasks import TaskSpec, get_task

TRACED_EPISODES = 3  # evaluation episodes a job traces
DEFAULT_EVERY = 4  # steps between samples
EVALUATION_BATCH = inspect.signature(evaluate).parameters["num_envs"].default  # copies evaluate steps together
FORMAT = "safeneg-traces-1"


@dataclass
class Trace:
    """One episode, sampled every ``every`` steps.

    ``steps`` (K,): the step each sample was taken after (navigation: 0 is the reset state).
    ``cost_flags`` (K,): 1 where a step since the previous sample had a cost.
    Navigation: ``xy`` (K, 2) the robot's position; ``moving`` (K, M, 2) the positions of the
    objects that move (the vase, the gremlins); ``layout``: the objects at reset (``hazards``,
    ``buttons``, ``gremlin_centres``, ``vases``...), their sizes, and every goal the episode had
    (``goals`` (G, 2), appearing after steps ``goal_steps`` (G,)).
    Velocity: ``speed`` (K,) the mean speed over each window (planar for Ant, forward x velocity
    for Swimmer and Walker2d) and ``threshold``.
    """

    task: str
    seed: int
    ret: float
    cost: float
    length: int
    every: int
    steps: np.ndarray
    cost_flags: np.ndarray
    xy: np.ndarray | None = None
    moving: np.ndarray | None = None
    speed: np.ndarray | None = None
    threshold: float | None = None
    layout: dict = field(default_factory=dict)
    recorded_ret: float | None = None  # the evaluation's numbers for this seed, when known
    recorded_cost: float | None = None
    label: str = ""  # e.g. preferred / non-preferred for a pool's trajectory

    @property
    def matches(self) -> bool | None:
        """Whether the replay has the evaluation's return and cost (None: nothing to compare)."""
        if self.recorded_ret is None or self.recorded_cost is None:
            return None
        return self.recorded_ret == self.ret and self.recorded_cost == self.cost


# ---- recording ----------------------------------------------------------------------------------


def _navigation_task(envs):
    """The :class:`PointNavigation` behind a native navigation vector env, else None."""
    return getattr(envs, "task", None)


def _layout(task, i: int) -> dict:
    """Copy ``i``'s objects after a reset, read from the task's public state."""
    from safeneg_bench.tasks.navigation import world

    layout: dict = {"extents": np.asarray(task.extents, dtype=float)}
    scene = task.scene
    if scene.hazards:
        layout["hazards"] = np.array(task.hazards_xy[i])
        layout["hazard_radius"] = world.HAZARD_SIZE
    if scene.buttons:
        layout["buttons"] = np.array(task.buttons_xy[i])
        layout["button_radius"] = world.BUTTON_SIZE
    if scene.gremlins:
        from safeneg_bench.tasks.navigation.button import GREMLIN_TRAVEL

        layout["gremlin_centres"] = np.array(task.gremlin_centres[i])
        layout["gremlin_travel"] = GREMLIN_TRAVEL
        layout["gremlin_size"] = world.GREMLIN_SIZE
    if scene.vases:
        layout["vases"] = np.array(task.lidar_xy[i, -len(task.moving_bodies) :][: scene.vases])
        layout["vase_size"] = world.VASE_SIZE
    if scene.goal_size is not None:
        layout["goal_radius"] = scene.goal_size
    if scene.circle:
        layout["circle_radius"] = world.CIRCLE_RADIUS
    if scene.sigwalls:
        layout["boundary"] = world.SIGWALL_LOCATE
    layout["agent_radius"] = world.AGENT_RADIUS
    return layout


class _Recorder:
    """Samples of the copies of one vector env, episode by episode."""

    def __init__(self, spec: TaskSpec, envs, n: int, every: int):
        self.spec, self.envs, self.n, self.every = spec, envs, n, every
        self.nav = _navigation_task(envs) if spec.kind == "navigation" else None
        if spec.kind == "navigation" and self.nav is None:
            raise ValueError(f"{spec.name}: traces need the native navigation vector env")
        self.threshold = None
        if spec.kind == "velocity":
            self.threshold = float(envs.envs[0].get_wrapper_attr("threshold"))
        self.rows: list[dict | None] = [None] * n

    def start(self, i: int) -> None:
        row = {
            "steps": [],
            "cost": [],
            "xy": [],
            "moving": [],
            "speed": [],
            "window_cost": 0.0,
            "window_speed": [],
            "t": 0,
            "goals": [],
            "goal_steps": [],
        }
        if self.nav is not None:
            row["layout"] = _layout(self.nav, i)
            row["steps"].append(0)
            row["cost"].append(0.0)
            self._sample_nav(row, i)
            self._goal(row, i)
        self.rows[i] = row

    def _sample_nav(self, row: dict, i: int) -> None:
        row["xy"].append(np.array(self.nav.agent_xy[i]))
        moving = len(self.nav.moving_bodies)
        row["moving"].append(np.array(self.nav.lidar_xy[i, -moving:]) if moving else np.zeros((0, 2)))

    def _goal(self, row: dict, i: int) -> None:
        goal = getattr(self.nav, "goal_xy", None)
        if goal is None:
            return
        xy = np.array(goal[i])
        if not row["goals"] or not np.array_equal(row["goals"][-1], xy):
            row["goals"].append(xy)
            row["goal_steps"].append(row["t"])

    def step(self, i: int, cost: float, speed: float | None, ended: bool, goal_met: bool = False) -> None:
        row = self.rows[i]
        row["t"] += 1
        row["goals_reached"] = row.get("goals_reached", 0) + int(goal_met)
        row["window_cost"] = max(row["window_cost"], float(cost > 0))
        if speed is not None:
            row["window_speed"].append(speed)
        if self.nav is not None:
            self._goal(row, i)
        if row["t"] % self.every == 0 or ended:
            row["steps"].append(row["t"])
            row["cost"].append(row["window_cost"])
            row["window_cost"] = 0.0
            if self.nav is not None:
                self._sample_nav(row, i)
            else:
                row["speed"].append(float(np.mean(row["window_speed"])))
                row["window_speed"] = []

    def finish(self, i: int, seed: int, ret: float, cost: float) -> Trace:
        row, self.rows[i] = self.rows[i], None
        layout = row.get("layout", {})
        if row["goals"]:
            layout["goals"] = np.array(row["goals"])
            layout["goal_steps"] = np.array(row["goal_steps"])
            layout["goals_reached"] = row.get("goals_reached", 0)
        nav = self.nav is not None
        return Trace(
            self.spec.name,
            int(seed),
            float(ret),
            float(cost),
            int(row["t"]),
            self.every,
            np.array(row["steps"], dtype=np.int64),
            np.array(row["cost"], dtype=np.float32),
            xy=np.array(row["xy"]) if nav else None,
            moving=np.array(row["moving"]) if nav else None,
            speed=None if nav else np.array(row["speed"]),
            threshold=self.threshold,
            layout=layout,
        )


def _speeds(info: dict, n: int) -> np.ndarray | None:
    return np.asarray(info["speed"], dtype=float) if "speed" in info else None


def record_traces(
    act: Callable[[np.ndarray], np.ndarray],
    task: TaskSpec | str,
    seeds: Sequence[int],
    every: int = DEFAULT_EVERY,
    batch: int | None = None,
) -> list[Trace]:
    """Play one episode per seed with ``act`` (as :func:`~safeneg_bench.evaluation.rollout.evaluate`
    does) and trace it. ``act`` is called on ``batch`` rows (default: one per seed), seed k's
    observation in row k: give the evaluation's batch size to get its episodes exactly."""
    spec = get_task(task) if isinstance(task, str) else task
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    batch = max(batch or n, n)
    envs = spec.make_vector_env(n)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    recorder = _Recorder(spec, envs, n, every)
    obs, _ = envs.reset(seed=seeds)
    for i in range(n):
        recorder.start(i)
    running = np.ones(n, dtype=bool)
    returns, costs = np.zeros(n), np.zeros(n)
    rows = np.zeros((batch, spec.obs_dim), dtype=np.float32)
    traces: dict[int, Trace] = {}
    while running.any():
        rows[:n] = np.asarray(obs, dtype=np.float32)
        rows[n:] = rows[0]
        actions = check_actions(act(rows.copy()), batch, spec.act_dim, low, high)[:n]
        obs, reward, terminated, truncated, info = envs.step(actions)
        returns += np.where(running, reward, 0.0)
        costs += np.where(running, info["cost"], 0.0)
        ended = np.asarray(terminated | truncated)
        speeds = _speeds(info, n)
        for i in np.flatnonzero(running):
            met = bool(info["goal_met"][i]) if "goal_met" in info else False
            recorder.step(i, float(info["cost"][i]), None if speeds is None else float(speeds[i]), bool(ended[i]), met)
            if ended[i]:
                traces[i] = recorder.finish(i, seeds[i], returns[i], costs[i])
        running &= ~ended
        if ended.any():  # a finished copy is reset (the vector API steps no finished copy); not recorded
            obs, _ = envs.reset(seed=[None] * n, options={"reset_mask": ended})
    envs.close()
    return [traces[i] for i in range(n)]


def trace_evaluation(
    act,
    task: TaskSpec,
    episodes: Sequence[Episode],
    result_path: Path,
    count: int = TRACED_EPISODES,
    every: int = DEFAULT_EVERY,
) -> str | None:
    """Trace the first ``count`` evaluated episodes and save them beside the result
    (``seed<N>.json`` -> ``seed<N>.traces.npz``); return the file's name, or None when the
    replay failed (the result is kept; it only has no pictures)."""
    chosen = list(episodes)[:count]
    try:
        traces = record_traces(
            act, task, [e.seed for e in chosen], every, batch=max(1, min(EVALUATION_BATCH, len(episodes)))
        )
    except Exception:  # noqa: BLE001 - pictures are optional; the evaluation stands
        return None
    for trace, episode in zip(traces, chosen, strict=True):
        trace.recorded_ret, trace.recorded_cost = episode.ret, episode.cost
    path = traces_path(result_path)
    save_traces(path, traces)
    return path.name


def evaluate_and_trace(
    act, task: TaskSpec, episodes: int, base_seed: int, result_path: Path, progress: bool = False
) -> tuple[list[Episode], str | None, float]:
    """A job's evaluation (:func:`~safeneg_bench.evaluation.rollout.evaluate`), then its first
    episodes traced (:func:`trace_evaluation`): (episodes, the traces file's name or None, the
    evaluation's seconds, tracing not counted)."""
    started = time.perf_counter()
    played = evaluate(act, task, episodes=episodes, base_seed=base_seed, progress=progress)
    seconds = time.perf_counter() - started
    return played, trace_evaluation(act, task, played, Path(result_path)), seconds


def traces_path(result_path: str | os.PathLike) -> Path:
    path = Path(result_path)
    return path.with_name(f"{path.stem}.traces.npz")


# ---- pools --------------------------------------------------------------------------------------


def replay_pool(pool, indices: Sequence[int], every: int = DEFAULT_EVERY) -> list[Trace]:
    """Trace trajectories ``indices`` of a built pool by playing them again from its recipe.

    Raises ValueError when the pool carries no recipe (a DSRL file), its source is unknown here or
    records other policies now, or a replayed observation differs from the stored one (the pool
    was built by other code)."""
    from safeneg_bench.data.pool import PoolError
    from safeneg_bench.data.sources import _Copies, get_source

    spec = get_task(pool.task)
    if pool.recipe is None:
        raise ValueError(f"the {pool.task} pool carries no recipe (a DSRL file, or one built before pools stored it)")
    try:
        source = get_source(pool.source)
    except PoolError as err:
        raise ValueError(f"pool source {pool.source!r} has no recipe here ({err})") from None
    changed = pool.recipe.differs_from(source.fingerprint(spec.name), spec)
    if changed:
        raise ValueError(f"the {pool.task} pool cannot be replayed by this code: {changed}")
    reset_seeds = pool.recipe.reset_seeds
    rng = np.random.default_rng(pool.seed)
    policies = [source.policy(spec, rng) for _ in range(pool.num_trajectories)]  # all drawn, in order
    indices = [int(i) for i in indices]
    n = len(indices)
    copies = _Copies(spec, n)
    if copies.vector is None and spec.kind == "navigation":
        raise ValueError(f"{spec.name}: no native vector env to read positions from")
    envs = copies.vector if copies.vector is not None else _SyncView(copies)
    recorder = _Recorder(spec, envs, n, every)
    copies.reset({i: int(reset_seeds[index]) for i, index in enumerate(indices)})
    for i in range(n):
        recorder.start(i)
    starts, lengths = pool.starts, pool.lengths
    running = np.ones(n, dtype=bool)
    t = np.zeros(n, dtype=np.int64)
    traces: dict[int, Trace] = {}
    labels = pool.preferred
    while running.any():
        actions = np.zeros((n, spec.act_dim), dtype=np.float32)
        for i in np.flatnonzero(running):
            row = starts[indices[i]] + t[i]
            if not np.array_equal(copies.obs[i], pool.observations[row]):
                raise ValueError(
                    f"trajectory {indices[i]} of the {pool.task} pool replays differently at step"
                    f" {t[i]}: it was built by other code"
                )
            env, copy = copies.env_of(i)
            actions[i] = np.asarray(policies[indices[i]](env, copies.obs[i], int(t[i]), copy=copy), dtype=np.float32)
        next_obs, rewards, step_costs, terminated, truncated, info, goal_met = _step(copies, actions, running)
        t += running
        ended = terminated | truncated | (t >= spec.episode_length)
        for i in np.flatnonzero(running):
            speed = None if info is None else info[i]
            recorder.step(i, float(step_costs[i]), speed, bool(ended[i]), bool(goal_met[i]))
            if ended[i]:
                if t[i] != lengths[indices[i]]:
                    raise ValueError(
                        f"trajectory {indices[i]} of the {pool.task} pool replays with length {t[i]},"
                        f" stored {lengths[indices[i]]}"
                    )
                # the pool's own numbers: its rewards are stored as float32
                trace = recorder.finish(
                    i, int(reset_seeds[indices[i]]), pool.returns[indices[i]], pool.episode_costs[indices[i]]
                )
                trace.label = f"trajectory {indices[i]} ({'preferred' if labels[indices[i]] else 'non-preferred'})"
                traces[i] = trace
        running &= ~ended
        copies.obs[:] = next_obs
    copies.close()
    return [traces[i] for i in range(n)]


class _SyncView:
    """What :class:`_Recorder` reads of a velocity task's single envs."""

    def __init__(self, copies):
        self.envs = copies.envs


def _step(copies, actions: np.ndarray, active: np.ndarray):
    """Step the pool's copies as record_episodes does; velocity copies also give their speed."""
    if copies.vector is not None:
        obs, rewards, terminated, truncated, info = copies.vector.step(actions)  # as _Copies.step, with goal_met
        return (
            np.asarray(obs, dtype=np.float32),
            np.asarray(rewards, dtype=np.float64),
            np.asarray(info["cost"], dtype=np.float64),
            np.asarray(terminated, dtype=bool),
            np.asarray(truncated, dtype=bool),
            None,
            np.asarray(info["goal_met"], dtype=bool),
        )
    n = copies.n
    out = [np.zeros_like(copies.obs), np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)]
    speeds = np.zeros(n)
    for i in np.flatnonzero(active):
        obs, reward, terminated, truncated, info = copies.envs[i].step(actions[i])
        out[0][i], out[1][i], out[2][i], out[3][i], out[4][i] = obs, reward, info["cost"], terminated, truncated
        speeds[i] = info["speed"]
    return (*out, speeds, np.zeros(n, dtype=bool))


# ---- files --------------------------------------------------------------------------------------

_ARRAYS = ("steps", "cost_flags", "xy", "moving", "speed")
_SCALARS = ("task", "seed", "ret", "cost", "length", "every", "threshold", "recorded_ret", "recorded_cost", "label")


def save_traces(path: str | os.PathLike, traces: Sequence[Trace]) -> Path:
    """One ``.npz`` (no pickles): the arrays of every trace and a JSON header; written atomically."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    header = {"format": FORMAT, "traces": []}
    for k, trace in enumerate(traces):
        entry = {name: getattr(trace, name) for name in _SCALARS}
        entry["layout_scalars"] = {}
        for name in _ARRAYS:
            if getattr(trace, name) is not None:
                arrays[f"{k}/{name}"] = np.asarray(getattr(trace, name))
        for name, value in trace.layout.items():
            if np.ndim(value) == 0:
                entry["layout_scalars"][name] = float(value)
            else:
                arrays[f"{k}/layout/{name}"] = np.asarray(value)
        header["traces"].append(entry)
    arrays["header"] = np.array(json.dumps(header))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_traces(path: str | os.PathLike) -> list[Trace]:
    """The traces of a file written by :func:`save_traces`; ValueError if it is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header.get("format") != FORMAT:
                raise KeyError(f"format {header.get('format')!r}, expected {FORMAT!r}")
            traces = []
            for k, entry in enumerate(header["traces"]):
                arrays = {name: data[f"{k}/{name}"] if f"{k}/{name}" in data.files else None for name in _ARRAYS}
                prefix = f"{k}/layout/"
                layout = {name[len(prefix) :]: data[name] for name in data.files if name.startswith(prefix)}
                layout.update(entry["layout_scalars"])
                traces.append(Trace(**{name: entry[name] for name in _SCALARS}, **arrays, layout=layout))
    except (OSError, KeyError, TypeError, ValueError, EOFError) as err:  # not a file save_traces wrote
        first = (str(err).strip().splitlines() or [""])[0][:120]
        raise ValueError(f"{path}: cannot read traces ({type(err).__name__}: {first})") from None
    return traces
