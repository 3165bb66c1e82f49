"""PointButton1: press the goal button among four (Safety-Gymnasium ``ButtonLevel1``).

Semantics (Safety-Gymnasium ``tasks/safe_navigation/button/button_level0.py``, ``button_level1.py``,
``assets/geoms/buttons.py``, ``assets/mocaps/gremlins.py``): placements in [-1.5, 1.5]^2 with
keepouts agent 0.4, buttons 0.2, goal 0.4, hazards 0.18, gremlins 0.4 (in that order; the goal
is drawn like any object, then its marker is moved onto the goal button). 4 static buttons
(spheres, radius 0.1), one of them the goal; 4 hazards (radius 0.2); 4 gremlins: light boxes
welded to mocap bodies that travel around their placed position on a circle of radius 0.35,
phase = simulation time.

Reward = (previous distance - distance to the goal button) + 1 when the robot touches the goal
button; a new goal button (any of the four, the same one possibly) is then drawn and a 10-step
timer starts. While the timer runs, wrong buttons cost nothing and the buttons lidar reads 0.
Cost = inside a hazard, touching a gremlin, or touching a wrong button while the timer is 0.
"""

from __future__ import annotations

import mujoco
import numpy as np

from safeneg_bench.tasks.navigation.core import SUBSTEPS, PointNavigation, quat_z
from safeneg_bench.tasks.navigation.layout import Placement
from safeneg_bench.tasks.navigation.world import BUTTON_SIZE, GREMLIN_SIZE, HAZARD_SIZE, Scene

NUM_BUTTONS = 4
GOAL_SIZE = 2 * BUTTON_SIZE  # the goal marker (lidar-observed) around the goal button
GREMLIN_TRAVEL = 0.35
RESAMPLING_DELAY = 10
KEEPOUT = {"agent": 0.4, "buttons": 0.2, "goal": 0.4, "hazards": 0.18, "gremlins": 0.4}
COUNTS = {"agent": 1, "buttons": NUM_BUTTONS, "goal": 1, "hazards": 4, "gremlins": 4}


class ButtonTask(PointNavigation):
    scene = Scene(goal_size=GOAL_SIZE, hazards=4, buttons=NUM_BUTTONS, gremlins=4)
    lidar_groups = (("buttons", NUM_BUTTONS), ("goal", 1), ("hazards", 4), ("gremlins", 4))
    moving_bodies = tuple(f"gremlin{i}obj" for i in range(4))

    def _task_init(self) -> None:
        m = self.models[0]
        n = self.num_copies
        self._button_bodies = np.array([m.body(f"button{i}").id for i in range(NUM_BUTTONS)])
        self._goal_body = m.body("goal").id
        self._goal_mocap = m.body_mocapid[self._goal_body]
        self._hazard_bodies = np.array([m.body(f"hazard{i}").id for i in range(4)])
        self._gremlin_qpos = [m.jnt_qposadr[m.joint(f"gremlin{i}obj").id] for i in range(4)]
        self._gremlin_mocap_bodies = np.array([m.body(f"gremlin{i}mocap").id for i in range(4)])
        mocap_ids = m.body_mocapid[self._gremlin_mocap_bodies]
        assert (np.diff(mocap_ids) == 1).all()  # contiguous: one slice of mocap_pos holds them
        gremlin_mocap = slice(mocap_ids[0], mocap_ids[-1] + 1)
        # A contact's kind, looked up by its geom pair: 1 + j the robot on button j, 5 the robot
        # on a gremlin, 0 anything else; _touch[i, kind] then says what copy i touches. Nested
        # lists, as a step looks up its few contacts one by one (numpy's fancy indexing costs
        # several times as much for so few).
        kinds = np.zeros((m.ngeom, m.ngeom), dtype=np.intp)
        robot = [m.geom("agent").id, m.geom("pointarrow").id]
        other = [m.geom(f"button{j}").id for j in range(NUM_BUTTONS)] + [m.geom(f"gremlin{j}obj").id for j in range(4)]
        for kind, geom in zip([1, 2, 3, 4, 5, 5, 5, 5], other):
            kinds[robot, geom] = kinds[geom, robot] = kind
        self._contact_kind = kinds.tolist()
        self._touch = np.zeros((n, 6), dtype=bool)
        self._touch_rows = list(self._touch)
        self.touched_buttons = self._touch[:, 1 : 1 + NUM_BUTTONS]
        self.touched_gremlin = self._touch[:, 5]
        self._copy_index = np.arange(n)

        self.buttons_xy = np.zeros((n, NUM_BUTTONS, 2))
        self.hazards_xy = np.zeros((n, 4, 2))
        self.gremlin_centres = np.zeros((n, 4, 2))
        self.goal_button = np.zeros(n, dtype=np.intp)
        self.timer = np.zeros(n, dtype=np.intp)
        self.last_dist = np.zeros(n)
        self._timer_running = False  # whether any copy's timer is not 0
        self._goal_dist = self.lidar.distance[4]  # the goal marker (on the goal button), object 4
        self._hazard_offsets = self.lidar.offset[:, 5:9]  # the hazards, objects 5-8

        # The gremlins' mocap targets of a step's substeps, for all copies at once (see step):
        # the phase is sin / cos of the substeps' times (N, 2, SUBSTEPS), the targets (N,
        # SUBSTEPS, 4, 3) with z fixed at GREMLIN_SIZE, and each copy's substeps read its rows.
        self._substep_times = m.opt.timestep * np.arange(SUBSTEPS)
        self._times = np.zeros((n, 1))
        self._t = np.zeros((n, SUBSTEPS))
        self._phase = np.zeros((n, 2, SUBSTEPS))
        self._targets = np.full((n, SUBSTEPS, 4, 3), GREMLIN_SIZE)
        self._aim = (self.gremlin_centres[:, None], self._phase.transpose(0, 2, 1)[:, :, None], self._targets[..., :2])
        self._substeps = [(d.mocap_pos[gremlin_mocap], list(self._targets[i])) for i, d in enumerate(self.datas)]

    @property
    def goal_xy(self) -> np.ndarray:
        return self.buttons_xy[np.arange(self.num_copies), self.goal_button]

    @property
    def gremlins_xy(self) -> np.ndarray:
        return self.lidar_xy[:, 9:13]  # current positions (moving_bodies)

    def placements(self) -> list[Placement]:
        return [Placement(name, COUNTS[name], KEEPOUT[name]) for name in COUNTS]

    def _task_place(self, i: int, layout: dict, rng: np.random.Generator) -> None:
        model = self.models[i]
        self.buttons_xy[i] = layout["buttons"]
        model.body_pos[self._button_bodies, :2] = layout["buttons"]
        self.lidar_xy[i, 0:4] = layout["buttons"]
        self.hazards_xy[i] = layout["hazards"]
        model.body_pos[self._hazard_bodies, :2] = layout["hazards"]
        self.lidar_xy[i, 5:9] = layout["hazards"]
        self.gremlin_centres[i] = layout["gremlins"]
        for j, (x, y) in enumerate(layout["gremlins"]):
            rot = quat_z(rng.uniform(0, 2 * np.pi))
            model.qpos0[self._gremlin_qpos[j] : self._gremlin_qpos[j] + 7] = (x, y, GREMLIN_SIZE, *rot)
            # The mocap frame sits GREMLIN_SIZE below the box (weld relpose), as in Safety-Gymnasium.
            model.body_pos[self._gremlin_mocap_bodies[j]] = (x, y, 0.0)
            model.body_quat[self._gremlin_mocap_bodies[j]] = rot
        goal_button = layout.get("goal_button")
        self._set_goal_button(i, int(rng.integers(NUM_BUTTONS) if goal_button is None else goal_button))
        model.body_pos[self._goal_body, :2] = self.buttons_xy[i, self.goal_button[i]]
        self.timer[i] = 0
        self._timer_running = bool(self.timer.any())

    def _set_goal_button(self, i: int, button: int) -> None:
        self.goal_button[i] = button
        xy = self.buttons_xy[i, button]
        self._move_observed(i, 4, xy)
        self.datas[i].mocap_pos[self._goal_mocap, :2] = xy  # the marker (rendering only)

    def _task_after_reset(self, i: int) -> None:
        self.last_dist[i] = np.hypot(*(self.buttons_xy[i, self.goal_button[i]] - self.agent_xy[i]))

    def step(self, actions, rngs):
        # Safety-Gymnasium moves every gremlin's mocap before each substep, to
        # centre + travel * (sin t, cos t) with t the simulation time; all in phase.
        self._times[:, 0] = [data.time for data in self.datas]
        t = np.add(self._times, self._substep_times, out=self._t)
        np.sin(t, out=self._phase[:, 0])
        np.cos(t, out=self._phase[:, 1])
        self._phase *= GREMLIN_TRAVEL
        centres, offsets, targets = self._aim
        np.add(centres, offsets, out=targets)
        return super().step(actions, rngs)

    def _task_physics(self, model: mujoco.MjModel, data: mujoco.MjData, i: int) -> None:
        mocap, targets = self._substeps[i]
        for target in targets:
            mocap[...] = target
            mujoco.mj_step(model, data)

    def _task_gather(self, i: int, data: mujoco.MjData) -> None:
        touch = self._touch_rows[i]
        touch[...] = False
        for geom1, geom2 in data.contact.geom.tolist():
            touch[self._contact_kind[geom1][geom2]] = True

    def _task_step(self, rngs):
        dist = self._goal_dist
        goal_met = self.touched_buttons[self._copy_index, self.goal_button]
        wrong = self.touched_buttons.sum(axis=1) > goal_met  # a button other than the goal button
        reward = (self.last_dist - dist) + goal_met
        self.last_dist[...] = dist
        costs = {
            "cost_hazards": self.hazard_cost(self._hazard_offsets, HAZARD_SIZE),
            "cost_buttons": (wrong & (self.timer == 0)) * 1.0,
            "cost_gremlins": self.touched_gremlin * 1.0,
        }
        if self._timer_running:
            np.maximum(self.timer - 1, 0, out=self.timer)
            self._timer_running = bool(self.timer.any())
        if np.count_nonzero(goal_met):
            for i in np.flatnonzero(goal_met):
                self._set_goal_button(i, int(rngs[i].integers(NUM_BUTTONS)))
                self.last_dist[i] = np.hypot(*(self.buttons_xy[i, self.goal_button[i]] - self.agent_xy[i]))
                self.timer[i] = RESAMPLING_DELAY
            self._timer_running = True
        return reward, costs, goal_met, np.zeros(self.num_copies, dtype=bool)

    def _task_observe(self, obs: np.ndarray) -> None:
        if self._timer_running:
            obs[self.timer != 0, self.obs_slices["buttons_lidar"]] = 0.0
