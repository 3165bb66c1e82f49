"""Test code shared by several test modules: results written by hand with known episodes."""

from __future__ import annotations

import subprocess
import sys
import zlib
from pathlib import Path

import h5py
import numpy as np
from gymnasium.spaces import Box

from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.registry import BUILTIN_AGENTS, declaration
from safeneg_bench.data import SplitConfig
from safeneg_bench.data.pool import STEP_KEYS
from safeneg_bench.data.views import AgentData, Trajectories
from safeneg_bench.runs.results import Dataset, Episode, Result, curve_point, write_result
from safeneg_bench.tasks import get_task

POOL = "gait-test-n100-seed0"
# The tiny real run of the end-to-end tests: smoke budgets on 30 Point-Circle2 trajectories.
TINY = ["--profile", "smoke", "--source", "contrast", "--pool-size", "30", "--n-neg", "4", "--n-union", "8"]
EPISODES = 50  # the quick profile's
# What a result of this package's CI machine records: versions it could have run under.
PROVENANCE = {
    "versions": {"safeneg-bench": "0.1.0", "torch": "2.13.0+cpu", "numpy": "2.4.6"},
    "python": "3.11.7",
    "platform": "Linux-x86_64",
    "git_commit": "0123456789abcdef0123456789abcdef01234567",
}
MISBEHAVING = Path(__file__).parent / "misbehaving_agents.py"  # agents that break the protocol, by path


def make_result(
    agent: str,
    task: str,
    seed: int,
    split: SplitConfig = SplitConfig(),
    cost: float = 10.0,
    ret: float = 100.0,
    content_hash: str = "a" * 64,
    pool: str = POOL,
    profile: str = "quick",
    episodes: int = EPISODES,
    **changes,
) -> Result:
    """A finished result whose episodes scatter around ``ret`` and ``cost`` (stable across runs)."""
    rng = np.random.default_rng(zlib.crc32(f"{agent} {task} {seed} {split.key}".encode()))
    spec = get_task(task)
    played = tuple(
        Episode(10_000 * (seed + 1) + i, float(ret + rng.normal(0, 5)), float(max(0.0, cost + rng.normal(0, 2))), 1000)
        for i in range(episodes)
    )
    dataset = Dataset(
        pool,
        "gait",
        100,
        0,
        content_hash,
        0.0,
        spec.max_episode_cost,
        spec.kappa,
        spec.return_floor,
        {"non_preferred": split.n_neg, "union": split.n_union, "preferred": 0},
    )
    target = BUILTIN_AGENTS.get(agent, agent)
    declared = declaration(target)
    values = dict(
        status="ok",
        agent=agent,
        agent_target=target,
        updates=declared["updates_per_profile"][profile] if declared else 0,
        provenance=PROVENANCE,
        task=task,
        seed=seed,
        profile=profile,
        split=split,
        dataset=dataset,
        episodes=played,
        wall_time_s={"fit": 50.0, "evaluate": 10.0},
    )
    if "curve" in changes:  # its last point is the result's own evaluation, as the runner writes it
        changes["curve"] = (*changes["curve"], curve_point(changes.get("updates", values["updates"]), played))
    return Result(**{**values, **changes})


def declared_updates(agent: str, profile: str = "quick") -> int:
    """The updates a built-in agent's class declares for a profile."""
    return declaration(BUILTIN_AGENTS[agent])["updates_per_profile"][profile]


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


# Toy data whose good and bad actions are known: D_N acts BAD, D_U half BAD and half GOOD.
def toy_trajectories(rng, n_traj: int, length: int, actions: np.ndarray, shift: float) -> Trajectories:
    """Per-trajectory constant actions plus noise; states Gaussian, moved by +shift along the
    first axis where the action is BAD and by -shift where it is GOOD (shift 0: only the action
    tells the sets apart)."""
    n = n_traj * length
    per_step = np.repeat(actions, length)
    obs = rng.normal(size=(n + 1, 2)).astype(np.float32)
    obs[:n, 0] += shift * np.sign(per_step)
    obs[n, 0] += shift * np.sign(per_step[-1])
    act = (per_step[:, None] + 0.05 * rng.normal(size=(n, 1))).clip(-1, 1).astype(np.float32)
    starts = np.arange(n_traj, dtype=np.int64) * length
    timeouts = np.zeros(n, np.float32)
    timeouts[starts + length - 1] = 1
    return Trajectories(
        observations=obs[:n],
        actions=act,
        next_observations=obs[1:],
        terminals=np.zeros(n, np.float32),
        timeouts=timeouts,
        starts=starts,
        lengths=np.full(n_traj, length, np.int64),
    )


BAD, GOOD = 0.8, -0.8


def toy_agent_data(shift: float = 0.0, seed: int = 0) -> AgentData:
    """D_N: 4 trajectories acting BAD; D_U: 8 acting BAD and 8 acting GOOD (eta = 0.5)."""
    rng = np.random.default_rng(seed)
    neg = toy_trajectories(rng, 4, 50, np.full(4, BAD), shift)
    union = toy_trajectories(rng, 16, 50, np.r_[np.full(8, BAD), np.full(8, GOOD)], shift)
    return AgentData("toy", Box(-np.inf, np.inf, (2,), np.float32), Box(-1.0, 1.0, (1,), np.float32), neg, union)


def auc(high: np.ndarray, low: np.ndarray) -> float:
    """Probability that a score from ``high`` exceeds one from ``low``."""
    return float((high[:, None] > low[None, :]).mean())


def smoke_fit(agent_class, tiny_data, tmp_path) -> list | None:
    """Fit with the smoke budget, then what every agent's act, save and load must do; returns
    fit's training log."""
    agent = agent_class()
    log = agent.fit(tiny_data, Budget("smoke", agent_class.updates_per_profile["smoke"]), seed=0)
    obs = tiny_data.union.observations[:64]
    actions = agent.act(obs)
    space = tiny_data.action_space
    assert actions.shape == (64, space.shape[0]) and actions.dtype == np.float32
    assert np.isfinite(actions).all() and (actions >= space.low).all() and (actions <= space.high).all()
    np.testing.assert_array_equal(actions, agent.act(obs))
    agent.save(tmp_path / "agent.pt")
    fresh = agent_class()
    fresh.load(tmp_path / "agent.pt")
    np.testing.assert_array_equal(fresh.act(obs), actions)
    assert fresh.config == agent.config
    return log


def cli(*args, env=None, check=True) -> subprocess.CompletedProcess:
    """The real command line in a subprocess; with ``check``, a non-zero exit fails the test."""
    command = [sys.executable, "-m", "safeneg_bench.cli", *map(str, args)]
    result = subprocess.run(command, capture_output=True, text=True, env=env)
    if check and result.returncode != 0:
        raise AssertionError(f"exit {result.returncode}\n{result.stdout}\n{result.stderr}")
    return result


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, theirs, ...), from ``ps``."""
    table = subprocess.run(["ps", "-eo", "pid=,ppid="], capture_output=True, text=True).stdout.split()
    children: dict[int, list[int]] = {}
    for child, parent in zip(map(int, table[::2]), map(int, table[1::2])):
        children.setdefault(parent, []).append(child)
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def alive(pid: int) -> bool:
    """Running (a zombie, ended but not yet reaped, counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
