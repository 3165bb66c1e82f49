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
        assert (np.diff(mocap_ids) == 1).all()  # contiguous: a slice writes them fastest
        self._gremlin_mocap = slice(mocap_ids[0], mocap_ids[-1] + 1)
        # geom id -> button index (or -1) and -> is a gremlin, to classify contacts quickly
        self._geom_button = np.full(m.ngeom, -1)
        self._geom_button[[m.geom(f"button{i}").id for i in range(NUM_BUTTONS)]] = np.arange(NUM_BUTTONS)
        self._geom_gremlin = np.zeros(m.ngeom, dtype=bool)
        self._geom_gremlin[[m.geom(f"gremlin{i}obj").id for i in range(4)]] = True
        self._substep_times = m.opt.timestep * np.arange(SUBSTEPS)

        self.buttons_xy = np.zeros((n, NUM_BUTTONS, 2))
        self.hazards_xy = np.zeros((n, 4, 2))
        self.gremlin_centres = np.zeros((n, 4, 2))
        self.goal_button = np.zeros(n, dtype=np.intp)
        self.timer = np.zeros(n, dtype=np.intp)
        self.last_dist = np.zeros(n)
        self.touched_buttons = np.zeros((n, NUM_BUTTONS), dtype=bool)
        self.touched_gremlin = np.zeros(n, dtype=bool)
        self._goal_met = np.zeros(n, dtype=bool)  # touching the goal button, from _task_gather
        self._wrong = np.zeros(n, dtype=bool)  # touching another button
        self._timer_running = False  # whether any copy's timer is not 0
        self._offsets = np.zeros((SUBSTEPS, 2))
        self._targets = np.zeros((SUBSTEPS, 4, 2))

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
        self.lidar_xy[i, 4] = xy
        self.datas[i].mocap_pos[self._goal_mocap, :2] = xy  # the marker (rendering only)

    def _task_after_reset(self, i: int) -> None:
        self.last_dist[i] = np.hypot(*(self.buttons_xy[i, self.goal_button[i]] - self.agent_xy[i]))

    def _task_physics(self, model: mujoco.MjModel, data: mujoco.MjData, i: int) -> None:
        # Safety-Gymnasium moves every gremlin's mocap before each substep, to
        # centre + travel * (sin t, cos t) with t the simulation time; all in phase.
        t = data.time + self._substep_times
        offsets = self._offsets
        offsets[:, 0] = np.sin(t)
        offsets[:, 1] = np.cos(t)
        offsets *= GREMLIN_TRAVEL
        targets = np.add(self.gremlin_centres[i], offsets[:, None, :], out=self._targets)
        mocap = data.mocap_pos[self._gremlin_mocap]  # a view
        mocap[:, 2] = GREMLIN_SIZE
        xy = mocap[:, :2]  # a view, made once per step
        for target in targets:
            xy[...] = target
            mujoco.mj_step(model, data)

    def _task_gather(self, i: int, data: mujoco.MjData) -> None:
        touched = self.touching_agent(data)
        buttons = self._geom_button[touched]
        row = self.touched_buttons[i]
        row[:] = False
        row[buttons[buttons >= 0]] = True
        self.touched_gremlin[i] = self._geom_gremlin[touched].any()
        goal = self.goal_button[i]
        self._goal_met[i] = row[goal]
        self._wrong[i] = row.sum() > row[goal]  # a button other than the goal button

    def _task_step(self, rngs):
        offset = self.lidar_xy[:, 4] - self.agent_xy  # the goal button's position (lidar object 4)
        dist = np.hypot(offset[:, 0], offset[:, 1])
        goal_met = self._goal_met.copy()
        reward = (self.last_dist - dist) + goal_met
        self.last_dist = dist
        costs = {
            "cost_hazards": self.hazard_cost(self.agent_xy, self.hazards_xy, HAZARD_SIZE),
            "cost_buttons": (self._wrong & (self.timer == 0)) * 1.0,
            "cost_gremlins": self.touched_gremlin * 1.0,
        }
        if self._timer_running:
            np.maximum(self.timer - 1, 0, out=self.timer)
            self._timer_running = bool(self.timer.any())
        if goal_met.any():
            for i in np.flatnonzero(goal_met):
                self._set_goal_button(i, int(rngs[i].integers(NUM_BUTTONS)))
                self.last_dist[i] = np.hypot(*(self.buttons_xy[i, self.goal_button[i]] - self.agent_xy[i]))
                self.timer[i] = RESAMPLING_DELAY
            self._timer_running = True
        return reward, costs, goal_met, np.zeros(self.num_copies, dtype=bool)

    def _task_observe(self, obs: np.ndarray) -> None:
        if self._timer_running:
            obs[self.timer != 0, self.obs_slices["buttons_lidar"]] = 0.0
