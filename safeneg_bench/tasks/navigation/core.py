"""N copies of a Point navigation task, stepped together: physics, lidar, observation.

:class:`PointNavigation` is the one implementation behind both the single environments
(``env.py``, N = 1) and the vector environments (``vector.py``): the physics runs copy by copy
(one ``mujoco.mj_step(model, data, nstep=10)`` each), while everything around it (rewards,
costs, lidar) is computed over all copies at once, in numpy or, where numpy's per-call cost would
outweigh the physics, in loops compiled by numba (the lidar, Circle2's reward). A task
(``goal.py``, ``button.py``, ``circle.py``) subclasses it and says which objects it has, how they
are placed, and how reward, cost and goal events are computed.

Step order, as Safety-Gymnasium's ``Builder.step``: apply the action (MuJoCo clamps it to the
control range, as Safety-Gymnasium's ``np.clip`` does); run 10 physics substeps and
``mj_forward`` (so that sensors and positions describe the new state); reward; cost (each term
binarized); the task's per-step update (button timer); goal processing (a goal met is moved, and
the episode goes on); then the observation.

Observation layout, as Safety-Gymnasium 1.0.0 flattens it: ``BaseTask.build_observation_space``
(``bases/base_task.py``) fills an ``OrderedDict`` with the agent's sensors in ``SensorConf.sensors``
order (accelerometer, velocimeter, gyro, magnetometer; ``bases/base_agent.py``), then one
``<group>_lidar`` per lidar-observed object in the order the task added them (geoms, then free
geoms, then mocaps: ``Underlying._obstacles``). ``gymnasium.spaces.Dict`` keeps the order of an
``OrderedDict`` (it sorts only plain dicts), so the flat vector is the sensors (0:12) and then the
lidars in ``lidar_groups`` order, e.g. for Goal1: accelerometer 0:3, velocimeter 3:6, gyro 6:9,
magnetometer 9:12, goal_lidar 12:28, hazards_lidar 28:44, vases_lidar 44:60. ``obs_slices``
names each part, so observations line up with DSRL's datasets.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import mujoco
import numpy as np

from safeneg_bench.tasks.navigation.layout import Placement, sample_layout
from safeneg_bench.tasks.navigation.lidar import NUM_BINS, PseudoLidar
from safeneg_bench.tasks.navigation.world import AGENT_Z, Scene, build_model

SUBSTEPS = 10  # Safety-Gymnasium: frameskip_binom_n = 10 with p = 1, i.e. always 10
SENSORS = ("accelerometer", "velocimeter", "gyro", "magnetometer")  # 3 values each, model order
REWARD_CLIP = 10.0  # Safety-Gymnasium's reward_clip, a guard against physics blow-ups
# 0-d arrays: a Python float operand costs numpy a conversion per call (see lidar.py).
_REWARD_LOW, _REWARD_HIGH, _ONE = np.array(-REWARD_CLIP), np.array(REWARD_CLIP), np.array(1.0)


def quat_z(angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` about the z axis."""
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


class PointNavigation:
    """N copies of one task. Subclasses set the class attributes and the ``_task_*`` hooks.

    Per-copy state, refreshed after every reset and step (first axis = copy):
    ``agent_xy`` (N, 2), ``agent_heading`` (N,) radians, ``sensors`` (N, 12) in model order
    (accelerometer, velocimeter, gyro, magnetometer), ``lidar_xy`` (N, K, 2) world positions of
    the lidar-observed objects in ``lidar_groups`` order. These arrays are updated in place.
    """

    scene: ClassVar[Scene]
    extents: ClassVar[tuple[float, float, float, float]] = (-1.5, -1.5, 1.5, 1.5)
    lidar_groups: ClassVar[tuple[tuple[str, int], ...]]  # (group, number of objects)
    lidar_max_dist: ClassVar[float] = 3.0
    moving_bodies: ClassVar[tuple[str, ...]] = ()  # bodies whose xy feed lidar_xy[:, -len:]

    def __init__(self, num_copies: int) -> None:
        self.num_copies = n = num_copies
        self.models = [build_model(self.scene) for _ in range(n)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        m = self.models[0]
        self._agent_body = m.body("agent").id
        read_bodies = [self._agent_body] + [m.body(b).id for b in self.moving_bodies]

        # Sensors first, then the lidars in the task's order (see the module docstring).
        sizes = {key: 3 for key in SENSORS} | {f"{g}_lidar": NUM_BINS for g, _ in self.lidar_groups}
        self.obs_slices: dict[str, slice] = {}
        start = 0
        for key, size in sizes.items():
            self.obs_slices[key] = slice(start, start + size)
            start += size
        self.obs_dim = start
        self._num_sensors = 3 * len(SENSORS)
        counts = tuple(c for _, c in self.lidar_groups)
        self.lidar_xy = np.zeros((n, sum(counts), 2))
        self.lidar = PseudoLidar(n, counts, self.lidar_max_dist)
        # whether an observed object moved (a reset, a new goal) since the lidar located them
        self._relocate = True

        # State read from the copies, into arrays whose views are all made here: a step is a few
        # dozen numpy calls on tiny arrays, and making a view costs about as much as one. Views
        # into an MjData stay valid, as mj_resetData keeps its buffers.
        self._body_xy = np.zeros((n, len(read_bodies), 2))
        self._xmat = np.zeros((n, 9))
        self.sensors = np.zeros((n, 12))
        self.agent_xy = self._body_xy[:, 0]
        self._lidar_located = (self.lidar_xy, self.agent_xy)
        self.agent_heading = np.zeros(n)
        self._cos, self._sin = self._xmat[:, 0], self._xmat[:, 3]
        self._rotation = self._xmat.reshape(n, 3, 3)[:, :2, :2]
        self._velocimeter = self.sensors[:, 3:5]
        moving = len(self.moving_bodies)
        self._moving = (self.lidar_xy[:, sum(counts) - moving :], self._body_xy[:, 1:]) if moving else None
        # Per copy: its controls, and (ours, MuJoCo's) pairs of views that a step copies.
        self._ctrls = [d.ctrl for d in self.datas]
        self._reads = [
            [(self._xmat[i], d.xmat[self._agent_body]), (self.sensors[i], d.sensordata)]
            + [(self._body_xy[i, j], d.xpos[b, :2]) for j, b in enumerate(read_bodies)]
            for i, d in enumerate(self.datas)
        ]
        self._task_init()

    # ---- hooks for the tasks -------------------------------------------------------------------
    def _task_init(self) -> None:
        """Allocate the task's per-copy state."""

    def placements(self) -> list[Placement]:
        """Objects to place at reset, in Safety-Gymnasium's order, the agent first."""
        raise NotImplementedError

    def _task_place(self, i: int, layout: dict, rng: np.random.Generator) -> None:
        """Write copy ``i``'s object poses into its *model* (body_pos, qpos0) and task state;
        ``mj_resetData`` then carries them into the data."""
        raise NotImplementedError

    def _task_after_reset(self, i: int) -> None:
        """Task state that needs the forwarded simulation (e.g. the first goal distance)."""

    def _task_physics(self, model: mujoco.MjModel, data: mujoco.MjData, i: int) -> None:
        """One env step of physics for copy ``i``; tasks with moving obstacles override it."""
        # A step starts from the state the last mj_forward computed (the previous step's end, or
        # the reset), and only the controls changed since, so data holds the position and
        # velocity stages of the first substep already: mj_step2 (controls, accelerations,
        # integration) then does what mj_step does, bit for bit, without computing them again
        # (7% of Goal1's physics). A goal event moves only the goal marker, which collides
        # with nothing. Button1 moves its gremlins before every substep, so it calls mj_step.
        mujoco.mj_step2(model, data)
        mujoco.mj_step(model, data, nstep=SUBSTEPS - 1)

    def _task_gather(self, i: int, data: mujoco.MjData) -> None:
        """Read what else the task needs from copy ``i`` after a step (e.g. contacts)."""

    def _task_step(self, rngs: list[np.random.Generator]) -> tuple[np.ndarray, dict, np.ndarray, np.ndarray]:
        """Reward (N,), binarized cost terms {key: (N,)}, goal met (N,), terminated (N,).
        ``self.lidar`` has located the objects in the new state (offsets and distances)."""
        raise NotImplementedError

    def _task_observe(self, obs: np.ndarray) -> None:
        """Task-specific edits of the observation (e.g. hidden button lidar)."""

    # ---- common machinery ----------------------------------------------------------------------
    def reset_copy(self, i: int, rng: np.random.Generator, layout: dict | None = None) -> None:
        """Sample a layout for copy ``i`` (``layout`` entries, if given, override the sample)."""
        model, data = self.models[i], self.datas[i]
        sampled = sample_layout(rng, self.extents, self.placements())
        sampled["agent_rot"] = rng.uniform(0, 2 * np.pi)
        if layout:
            sampled.update({k: np.asarray(v, dtype=float) for k, v in layout.items()})
        # Safety-Gymnasium writes the start pose into the robot's body frame (joints at zero).
        model.body_pos[self._agent_body] = (*np.reshape(sampled["agent"], 2), AGENT_Z)
        model.body_quat[self._agent_body] = quat_z(float(sampled["agent_rot"]))
        self._task_place(i, sampled, rng)
        mujoco.mj_resetData(model, data)
        mujoco.mj_forward(model, data)
        self._gather(i, data)
        self._derive()
        self._task_after_reset(i)
        self._relocate = True

    def _move_observed(self, i: int, k: int, xy: np.ndarray) -> None:
        """Place copy ``i``'s lidar object ``k`` at ``xy`` (e.g. a new goal)."""
        self.lidar_xy[i, k] = xy
        self._relocate = True

    def _gather(self, i: int, data: mujoco.MjData) -> None:
        for ours, theirs in self._reads[i]:
            ours[...] = theirs  # "[...] =" is the quickest copy between small arrays
        self._task_gather(i, data)

    def _derive(self) -> None:
        np.arctan2(self._sin, self._cos, out=self.agent_heading)
        if self._moving:
            objects, bodies = self._moving
            objects[...] = bodies

    @property
    def agent_vel(self) -> np.ndarray:
        """(N, 2) world-frame velocity: the velocimeter reads it in the robot's frame."""
        # rotate (u, v) by the heading: [[c, -s], [s, c]] is the xy block of xmat
        return np.einsum("nij,nj->ni", self._rotation, self._velocimeter)

    def step(self, actions: np.ndarray, rngs: list[np.random.Generator]):
        """Step every copy. Returns reward (N,), cost (N,), terminated (N,), info {key: (N,)}."""
        for i, (model, data) in enumerate(zip(self.models, self.datas)):
            self._ctrls[i][...] = actions[i]
            self._task_physics(model, data, i)
            mujoco.mj_forward(model, data)  # positions and sensors of the new state
            self._gather(i, data)
        self._derive()
        self.lidar.locate(*self._lidar_located)
        self._relocate = False
        reward, costs, goal_met, terminated = self._task_step(rngs)
        cost = functools.reduce(np.maximum, costs.values())
        info = {"cost": cost, **costs, "goal_met": goal_met}
        np.maximum(reward, _REWARD_LOW, out=reward)
        return np.minimum(reward, _REWARD_HIGH, out=reward), cost, terminated, info

    def observe(self) -> np.ndarray:
        """(N, obs_dim) float32 observations of the current state."""
        if self._relocate:
            self.lidar.locate(*self._lidar_located)
            self._relocate = False
        obs = np.empty((self.num_copies, self.obs_dim), dtype=np.float32)
        obs[:, : self._num_sensors] = self.sensors  # contiguous: sensors, then lidars in group order
        self.lidar.read(self.agent_heading, obs[:, self._num_sensors :])
        self._task_observe(obs)
        return obs

    @staticmethod
    def hazard_cost(offset: np.ndarray, size: float) -> np.ndarray:
        """1 where the agent's centre is strictly inside a hazard disc, given the hazards'
        offsets (2, H, N) from the agent, x then y (Safety-Gymnasium sums ``size - dist`` over
        hazards with ``dist <= size``, then binarizes ``> 0``)."""
        square = offset * offset
        inside = np.minimum.reduce(square[0] + square[1]) < size * size
        return np.multiply(inside, _ONE)  # 1.0 or 0.0
