"""What an agent receives: observations, actions, next observations, terminals, timeouts and
trajectory boundaries of D_N and D_U. Rewards, costs and labels are structurally absent: the
classes below have no such fields and own copies of their arrays, so nothing reachable from
them leads back to the pool.

Only the harness builds these views. :func:`for_agent` gives D_N and D_U; :func:`for_reference`
gives the BC-Pref reference D_P in place of D_U, and is called by the harness for the reference
agent alone: an agent has no way to ask for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium.spaces import Box

from safeneg_bench.data.pool import TrajectoryPool, trajectory_rows
from safeneg_bench.data.splits import Split

STEP_FIELDS = ("observations", "actions", "next_observations", "terminals", "timeouts")


def _owned(array: np.ndarray) -> np.ndarray:
    copy = np.array(array, dtype=np.float32, copy=True)
    copy.flags.writeable = False
    return copy


@dataclass(frozen=True, eq=False)
class Segments:
    """A batch of B segments of horizon H, shapes [B, H, ...]. ``mask[b, h]`` is 1 where step h
    lies inside the segment's trajectory (the valid-step set of NOPE's eq. 9)."""

    observations: np.ndarray
    actions: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    mask: np.ndarray


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Step-major arrays of a set of trajectories, with their boundaries."""

    observations: np.ndarray  # [N, obs_dim] float32
    actions: np.ndarray  # [N, act_dim] float32
    next_observations: np.ndarray  # [N, obs_dim] float32
    terminals: np.ndarray  # [N] float32, 1 where the episode ended in a terminal state
    timeouts: np.ndarray  # [N] float32, 1 where the episode was cut by the time limit
    starts: np.ndarray  # [T] int64, first row of each trajectory
    lengths: np.ndarray  # [T] int64

    @property
    def num_steps(self) -> int:
        return len(self.observations)

    @property
    def num_trajectories(self) -> int:
        return len(self.starts)

    def rows(self, trajectories: np.ndarray) -> np.ndarray:
        """The step rows of the trajectories at these indices, in this order."""
        return trajectory_rows(self.starts, self.lengths, trajectories)

    def subset(self, trajectories: np.ndarray) -> Trajectories:
        """The trajectories at these indices (in this order), as a view of their own."""
        trajectories = np.asarray(trajectories, dtype=np.int64)
        lengths = self.lengths[trajectories]
        rows = self.rows(trajectories)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        step = {key: _owned(getattr(self, key)[rows]) for key in STEP_FIELDS}
        return Trajectories(**step, starts=starts, lengths=lengths)

    def sample_steps(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """Row indices of a uniform batch of steps."""
        return rng.integers(0, self.num_steps, size=batch_size)

    def sample_segments(self, rng: np.random.Generator, batch_size: int, horizon: int) -> Segments:
        """B segments of H steps, each inside one trajectory; trajectories are drawn in proportion
        to their length and the segment start uniformly within it. Steps past the trajectory's end
        repeat its last step and are masked out."""
        index, mask = self.segment_rows(self.sample_steps(rng, batch_size), horizon)
        return Segments(
            self.observations[index],
            self.actions[index],
            self.next_observations[index],
            self.terminals[index],
            mask.astype(np.float32),
        )

    def segment_rows(self, rows: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """The rows of the segments of H steps starting at ``rows``, [B, H] (steps past the
        trajectory's end repeat its last row), and the mask of the valid steps, [B, H] bool."""
        traj = np.searchsorted(self.starts, rows, side="right") - 1
        ends = self.starts[traj] + self.lengths[traj]  # one past the last row
        index = rows[:, None] + np.arange(horizon)[None, :]
        mask = index < ends[:, None]
        return np.minimum(index, ends[:, None] - 1), mask


@dataclass(frozen=True, eq=False)
class AgentData:
    """Everything an agent is given to learn from."""

    task: str
    observation_space: Box
    action_space: Box
    non_preferred: Trajectories  # D_N
    union: Trajectories  # D_U (for the BC-Pref reference: D_P)


def _trajectories(pool: TrajectoryPool, trajectories: np.ndarray) -> Trajectories:
    rows = pool.step_indices(trajectories)
    lengths = pool.lengths[trajectories].astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    step = {key: _owned(getattr(pool, key)[rows]) for key in STEP_FIELDS}
    return Trajectories(**step, starts=starts, lengths=lengths)


def _spaces(pool: TrajectoryPool) -> tuple[Box, Box]:
    spec = pool.spec
    observation_space = Box(-np.inf, np.inf, (spec.obs_dim,), np.float32)
    # Every task's actions lie in [-1, 1] (gymnasium MuJoCo v5 and the Point robot).
    return observation_space, Box(-1.0, 1.0, (spec.act_dim,), np.float32)


def for_agent(pool: TrajectoryPool, split: Split) -> AgentData:
    obs_space, act_space = _spaces(pool)
    return AgentData(
        pool.task, obs_space, act_space, _trajectories(pool, split.non_preferred), _trajectories(pool, split.union)
    )


def for_reference(pool: TrajectoryPool, split: Split) -> AgentData:
    """The BC-Pref reference's view: D_P as its union set (harness-internal)."""
    obs_space, act_space = _spaces(pool)
    return AgentData(
        pool.task, obs_space, act_space, _trajectories(pool, split.non_preferred), _trajectories(pool, split.preferred)
    )
