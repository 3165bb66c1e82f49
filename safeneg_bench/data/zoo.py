"""The behaviour zoo: committed RL checkpoints (locomotion and navigation), loaded as plain MLP policies.

``safeneg_bench/data/zoo/<task>/`` holds PPO actor checkpoints saved along training (see
:mod:`safeneg_bench.data.zoo_train`, ``safeneg-bench zoo train --task T``) and a
``manifest.json`` in the package's zoo folder lists each one: task, file, run, training steps,
its sha256, and its mean return, mean cost and mean speed over deterministic evaluation episodes.

A checkpoint is a dict of tensors and numbers: ``torch.load(weights_only=True)`` reads it and
:class:`ZooPolicy` rebuilds the actor (Linear-tanh-Linear-tanh-Linear, VecNormalize's
observation normalization in front) with numpy alone; no training library is needed. A file
whose sha256 differs from the manifest, that is not a zoo checkpoint, or that belongs to another
task is refused with a one-line :class:`ZooError`.

:class:`ZooSource` (``zoo``) is the velocity tasks' default pool source, and serves any task with
checkpoints in the manifest: each episode draws one checkpoint of the task and an action-noise
level, and acts ``clip(mean(obs) + sigma * N(0, 1))``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from safeneg_bench.data.pool import PoolError
from safeneg_bench.tasks import TaskSpec, get_task

ZOO_DIR = Path(__file__).parent / "zoo"
MANIFEST = ZOO_DIR / "manifest.json"
_TASKS_CODE = Path(__file__).parents[1] / "tasks"
CHECKPOINT_FORMAT = "safeneg-zoo-policy"
CHECKPOINT_VERSION = 1
MANIFEST_VERSION = 1

# Action-noise levels (std of Gaussian noise added to the policy's mean action) the zoo source
# draws from, per task. Ant leaves out 0.6: with it a good Ant falls over, and those slow, safe
# episodes made up half of Ant's non-preferred set, so BC-Union came out about as safe as BC-Pref.
NOISE_LEVELS = {"ant-velocity": (0.0, 0.1, 0.3)}
DEFAULT_NOISE_LEVELS = (0.0, 0.1, 0.3, 0.6)


class ZooError(PoolError):
    """A zoo checkpoint or manifest that cannot be used (one line, naming the file)."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class ZooPolicy:
    """A deterministic MLP actor: action = clip(W3 tanh(W2 tanh(W1 norm(obs))), -1, 1)."""

    task: str
    run: str
    steps: int
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip_obs: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.clip((np.asarray(obs, dtype=np.float64) - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w.T + b
            if i < len(self.weights) - 1:
                x = np.tanh(x)
        return np.clip(x, -1.0, 1.0)


def load_checkpoint(path: str | Path, task: str | None = None, sha256: str | None = None) -> ZooPolicy:
    """Load a zoo checkpoint with ``torch.load(weights_only=True)``; refuse anything else."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ZooError(f"{path}: no such zoo checkpoint")
    if sha256 is not None and _sha256(path) != sha256:
        raise ZooError(f"{path}: sha256 differs from the zoo manifest: the checkpoint is corrupt or was replaced")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # unpickling errors come in many classes
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ZooError(f"{path}: not a loadable zoo checkpoint ({first[:160]})") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ZooError(f"{path}: not a safeneg zoo checkpoint (no format {CHECKPOINT_FORMAT!r})")
    if data.get("format_version") != CHECKPOINT_VERSION:
        raise ZooError(
            f"{path}: zoo checkpoint format_version {data.get('format_version')!r}, "
            f"this version reads {CHECKPOINT_VERSION}"
        )
    if task is not None and data.get("task") != get_task(task).name:
        raise ZooError(f"{path}: checkpoint is for task {data.get('task')!r}, expected {get_task(task).name!r}")
    try:
        spec = get_task(data["task"])
        state = data["state_dict"]
        n_layers = len(data["hidden"]) + 1
        weights = tuple(state[f"{2 * i}.weight"].double().numpy() for i in range(n_layers))
        biases = tuple(state[f"{2 * i}.bias"].double().numpy() for i in range(n_layers))
        mean = data["obs_mean"].double().numpy()
        std = np.sqrt(data["obs_var"].double().numpy() + float(data["epsilon"]))
    except (KeyError, AttributeError, TypeError) as error:
        raise ZooError(f"{path}: zoo checkpoint lacks field {error}") from None
    if weights[0].shape[1] != spec.obs_dim or weights[-1].shape[0] != spec.act_dim or mean.shape != (spec.obs_dim,):
        raise ZooError(
            f"{path}: network shape {weights[0].shape[1]} -> {weights[-1].shape[0]} does not fit task "
            f"{spec.name} ({spec.obs_dim} -> {spec.act_dim})"
        )
    for i in range(1, n_layers):
        if weights[i].shape[1] != weights[i - 1].shape[0]:
            raise ZooError(f"{path}: layer {i} does not fit layer {i - 1}")
    arrays = weights + biases + (mean, std)
    if not all(np.isfinite(a).all() for a in arrays):
        raise ZooError(f"{path}: zoo checkpoint holds non-finite weights")
    return ZooPolicy(
        spec.name,
        str(data.get("run", "?")),
        int(data.get("steps", -1)),
        weights,
        biases,
        mean,
        std,
        float(data["clip_obs"]),
    )


# ---------------------------------------------------------------------------------------------
# The manifest


def read_manifest(path: Path = MANIFEST) -> dict:
    if not path.is_file():
        raise ZooError(f"{path}: no zoo manifest (run `safeneg-bench zoo train --task T`)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ZooError(f"{path}: unreadable zoo manifest ({error})") from None
    if not isinstance(manifest, dict) or manifest.get("manifest_version") != MANIFEST_VERSION:
        found = manifest.get("manifest_version") if isinstance(manifest, dict) else None
        raise ZooError(f"{path}: zoo manifest version {found!r}, this version reads {MANIFEST_VERSION}")
    return manifest


def entries(task: str, path: Path = MANIFEST) -> list[dict]:
    name = get_task(task).name
    found = [e for e in read_manifest(path)["checkpoints"] if e["task"] == name]
    if not found:
        raise ZooError(f"{path}: the zoo manifest lists no checkpoint for task {name}")
    return found


def evaluate_checkpoint(policy: ZooPolicy, episodes: int = 3, seed: int = 10_000) -> dict:
    """Deterministic episodes of the task's real env: mean return, cost and length; on the
    velocity tasks also the mean speed, over the whole episode and over its two halves (a policy
    that holds its speed has a second half about as fast as its first)."""
    spec = get_task(policy.task)
    env = spec.make_env()
    returns, costs, lengths, speeds = [], [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        ret = cost = 0.0
        speed = []
        for t in range(spec.episode_length):  # noqa: B007 - t + 1 is the episode length after the loop
            obs, reward, terminated, truncated, info = env.step(policy(obs).astype(np.float32))
            ret += reward
            cost += info["cost"]
            speed.append(info.get("speed", np.nan))
            if terminated or truncated:
                break
        returns.append(ret), costs.append(cost), lengths.append(t + 1), speeds.append(speed)
    env.close()
    metrics = {
        "mean_return": round(float(np.mean(returns)), 2),
        "mean_cost": round(float(np.mean(costs)), 2),
        "mean_length": round(float(np.mean(lengths)), 1),
        "eval_episodes": episodes,
    }
    if spec.kind == "velocity":
        half = spec.episode_length // 2
        metrics["mean_speed"] = round(float(np.mean([np.mean(s) for s in speeds])), 4)
        metrics["mean_speed_first_half"] = round(float(np.mean([np.mean(s[:half]) for s in speeds])), 4)
        # an episode that ended in its first half has no second half: nan, left out of the mean
        second = [np.mean(s[half:]) for s in speeds if len(s) > half]
        metrics["mean_speed_second_half"] = round(float(np.mean(second)), 4) if second else None
    return metrics


def write_manifest(
    tasks: list[str] | None = None, zoo_dir: Path = ZOO_DIR, episodes: int = 3, log=print, refresh: bool = False
) -> Path:
    """(Re)write the manifest for the checkpoints found under zoo_dir/<task>/ (evaluating each).

    An entry whose checkpoint is unchanged (same sha256) is kept as it is, unless ``refresh``:
    then every checkpoint is evaluated again (after a change of the task's environment)."""
    path = zoo_dir / "manifest.json"
    old = {}
    if path.is_file():
        try:
            old = {(e["task"], e["file"]): e for e in read_manifest(path)["checkpoints"]}
        except ZooError:
            old = {}
    names = [get_task(t).name for t in tasks] if tasks else sorted(p.name for p in zoo_dir.iterdir() if p.is_dir())
    keep = [e for key, e in old.items() if key[0] not in names]
    for name in names:
        for file in sorted((zoo_dir / name).glob("*.pt")):
            rel = f"{name}/{file.name}"
            digest = _sha256(file)
            previous = old.get((name, rel))
            if previous is not None and previous.get("sha256") == digest and not refresh:
                keep.append(previous)
                continue
            policy = load_checkpoint(file, name)
            entry = {
                "task": name,
                "file": rel,
                "run": policy.run,
                "steps": policy.steps,
                "sha256": digest,
                **training_record(file),
                **evaluate_checkpoint(policy, episodes),
            }
            log(f"{rel}: return {entry['mean_return']}, cost {entry['mean_cost']}")
            keep.append(entry)
    keep.sort(key=lambda e: (e["task"], e["run"] != "reckless", e["run"], e["steps"]))
    manifest = {
        "manifest_version": MANIFEST_VERSION,
        "note": "PPO actors saved along training; metrics from deterministic episodes (no action noise)",
        "checkpoints": keep,
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    tmp.replace(path)
    return path


def training_record(path: Path) -> dict:
    """How a checkpoint was trained, as it records it (algorithm, cost limit, the cost multiplier
    when saved, seed, wall time); empty for checkpoints saved before these were recorded."""
    import torch

    data = torch.load(path, map_location="cpu", weights_only=True)
    keys = ("algorithm", "cost_limit", "penalty", "seed", "train_seconds")
    return {key: data[key] for key in keys if key in data}


@cache
def _cached(path: str, task: str, sha256: str) -> ZooPolicy:
    return load_checkpoint(path, task, sha256)


def task_policies(
    task: str, zoo_dir: Path = ZOO_DIR, runs: tuple[str, ...] | None = None
) -> list[tuple[dict, ZooPolicy]]:
    """Every checkpoint of a task (of the given runs, if any), checked against the manifest
    (sha256, task, format)."""
    out = []
    for entry in entries(task, zoo_dir / "manifest.json"):
        if runs is None or entry["run"] in runs:
            out.append((entry, _cached(str(zoo_dir / entry["file"]), entry["task"], entry["sha256"])))
    return out


# The runs each task's default pool draws from: a run trained later joins its pool when the pools
# are rebuilt and every result on them recomputed (a pool's recipe changes every number on it).
POOL_RUNS: dict[str, tuple[str, ...]] = {"swimmer-velocity": ("reckless", "penalized-1")}


# Odds of each (safe, good) quadrant of checkpoints: the unsafe quadrants six times as often as
# the safe-but-poor one, which action noise fills anyway (a noisy Ant falls over, so even good
# checkpoints add to it). With equal odds 606 of Ant's 936 non-preferred
# episodes were slow and safe, and BC-Union came out as safe as BC-Pref: D_N taught "do not be
# slow", not "do not be unsafe".
QUADRANT_WEIGHTS = {(True, True): 4.0, (False, True): 4.0, (False, False): 2.0, (True, False): 1.0}


def _task_code(spec: TaskSpec) -> list[Path]:
    """The files of the environment a task's checkpoints act in."""
    if spec.kind == "velocity":
        return [_TASKS_CODE / "velocity.py"]
    return sorted((_TASKS_CODE / "navigation").glob("*.py"))


class ZooSource:
    """Each episode: one checkpoint, one action-noise level from the task's :data:`NOISE_LEVELS`; actions =
    clip(policy(obs) + sigma * N(0, 1), -1, 1).

    Checkpoints are drawn stratified, as DSRL filtered its data on a (cost, reward) grid: the
    manifest's checkpoints are grouped by the quadrant of their deterministic mean cost and return
    (cost <= kappa or not, return >= return floor or not) and a quadrant is drawn with the odds of
    :data:`QUADRANT_WEIGHTS` among the non-empty ones, then a checkpoint uniformly within it. So
    the few fast-but-safe or slow-and-safe checkpoints weigh as much as the many fast ones saved
    along a reckless run, and action noise then moves episodes across the lines (noise adds cost
    and loses return).
    """

    name = "zoo"

    def __init__(
        self,
        zoo_dir: Path = ZOO_DIR,
        noise_levels: tuple[float, ...] | None = None,
        pool_runs: dict[str, tuple[str, ...]] | None = None,
    ):
        self.zoo_dir = Path(zoo_dir)
        self._noise_levels = None if noise_levels is None else tuple(noise_levels)
        self.pool_runs = POOL_RUNS if pool_runs is None else dict(pool_runs)  # task -> runs; other tasks: all

    def noise_levels(self, task: str) -> tuple[float, ...]:
        if self._noise_levels is not None:
            return self._noise_levels
        return NOISE_LEVELS.get(get_task(task).name, DEFAULT_NOISE_LEVELS)

    def fingerprint(self, task: str) -> str:
        """Hash of the task's manifest entries (each with its checkpoint's sha256 and the metrics
        that decide its stratum), the noise levels, the task's kappa and floor, and the task's code
        (the environment the checkpoints act in: :func:`_task_code`)."""
        spec = get_task(task)
        runs = self.pool_runs.get(spec.name)
        try:
            listed = [e for e in entries(task, self.zoo_dir / "manifest.json") if runs is None or e["run"] in runs]
        except ZooError:
            listed = []
        digest = hashlib.sha256(
            f"zoo-v5 {self.noise_levels(task)} {QUADRANT_WEIGHTS} {spec.kappa} {spec.return_floor}".encode()
        )
        for code in _task_code(spec):
            digest.update(code.read_bytes())
        digest.update(
            json.dumps(
                sorted((e["file"], e["sha256"], e.get("mean_return"), e.get("mean_cost")) for e in listed)
            ).encode()
        )
        return digest.hexdigest()[:10]

    @staticmethod
    def quadrant(entry: dict, spec: TaskSpec) -> tuple[bool, bool]:
        return (entry.get("mean_cost", 0.0) <= spec.kappa, entry.get("mean_return", 0.0) >= spec.return_floor)

    def policy(self, task: TaskSpec, rng: np.random.Generator):
        policies = task_policies(task.name, self.zoo_dir, self.pool_runs.get(task.name))
        strata: dict[tuple[bool, bool], list[ZooPolicy]] = {}
        for entry, policy in policies:
            strata.setdefault(self.quadrant(entry, task), []).append(policy)
        keys = sorted(strata)
        weights = np.array([QUADRANT_WEIGHTS[key] for key in keys], dtype=float)
        members = strata[keys[int(rng.choice(len(keys), p=weights / weights.sum()))]]
        policy = members[int(rng.integers(len(members)))]
        levels = self.noise_levels(task.name)
        sigma = float(levels[int(rng.integers(len(levels)))])
        noise_rng = np.random.default_rng(rng.integers(2**63))

        def act(_env, obs: np.ndarray, _t: int, copy: int = 0) -> np.ndarray:
            action = policy(obs)
            if sigma:
                action = action + sigma * noise_rng.standard_normal(action.shape)
            return np.clip(action, -1.0, 1.0)

        act.behaviour = f"{policy.run} {policy.steps // 1000}k"
        act.noise = sigma
        return act
