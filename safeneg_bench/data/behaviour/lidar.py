"""Behaviour for Point-Goal1 and Point-Button1 that reads only the observation: the ``lidar`` source.

Why it exists: the state-reading controllers of ``safeneg_bench.data.behaviour.scripted``
steer by the true positions, a stall counter and an arg-max over 32 headings. Their data is safe
(cautious Goal1 controllers: cost 0-3), but a policy cloned from it is not (cost 28-50): the
decision depends on things the observation does not show, and jumps where two headings tie. A
benchmark whose preferred demonstrations cannot be imitated from the observation fails its
quality gate (BC-Pref was less safe than BC-Union on both tasks). These controllers are a
smooth function of what an agent sees, so an agent that imitates them can in principle match
them.

The controller (a potential field with a tangential flow, after Khatib, "Real-time obstacle
avoidance for manipulators and mobile robots", 1986), all in the robot's frame:

- goal: decoded from the goal lidar (bin of the largest reading, the alias ratio of its two
  neighbours gives the angle inside the bin, the reading the distance, see ``lidar.py``); when
  the goal is out of lidar range the robot drives a left-hand circle until it sees it;
- obstacles: every lidar bin of an obstacle group with a reading is an obstacle point at the
  bin's centre angle and the reading's distance. A point within ``_INFLUENCE`` of its inflated
  radius pushes the desired direction away from itself and along its side, the side the goal
  lies on (ties go left), weighted by the square of how far it reaches in, more when ahead;
- drive: thrust and turn aim past the desired velocity by the velocimeter's velocity error (the
  robot slides); a cautious robot slows down near inflated discs.

Knobs, as for the state-reading controllers: ``risk`` in [0, 1] inflates each obstacle by 0.35 m
at 0, by nothing at about 0.64 and shrinks it by 0.2 m at 1 (cutting across hazards); ``speed`` the
cruise speed's fraction of the top speed (about 1.4 m/s); ``noise`` Gaussian action noise.
An inflated disc never covers the goal, so the goal stays reachable.
"""

from __future__ import annotations

import numpy as np

from safeneg_bench.data.behaviour import draw_knobs, file_digest, navigation_files
from safeneg_bench.data.pool import PoolError
from safeneg_bench.tasks import TaskSpec, get_task
from safeneg_bench.tasks.navigation.lidar import NUM_BINS
from safeneg_bench.tasks.navigation.world import HAZARD_SIZE

_BIN = 2 * np.pi / NUM_BINS
_BIN_DIRECTIONS = np.stack([np.cos(a := (np.arange(NUM_BINS) + 0.5) * _BIN), np.sin(a)], axis=1)  # (16, 2)
_LEFT_OF_BIN = np.stack([-_BIN_DIRECTIONS[:, 1], _BIN_DIRECTIONS[:, 0]], axis=1)
_CRUISE_SPEED = 1.4  # m/s, about the robot's top speed at full thrust
_DRIFT_GAIN = 1.0  # how far past the desired velocity the thrust aims, per m/s of velocity error
_THRUST_GAIN = 2.0  # forward command per m/s of aim along the heading
_TURN_GAIN = 3.0  # turning command per radian of heading error
_INFLUENCE = 0.5  # m beyond an inflated disc where it starts to push
_REPULSION = 3.0  # gains of the push away from an obstacle point and of the flow along its side;
_FLOW = 3.0  # measured on 16 cautious episodes: Goal1 cost 0.8, Button1 6.9 (1.5 / 1.5: 2.9, 58)
_SLOW_DISTANCE = 0.4  # a cautious robot slows down within this distance of an inflated disc ...
_SLOW_PACE = 0.4  # ... to this fraction of its cruise speed
HEED_FADE = 0.3  # how hard obstacles push falls linearly to nothing over the last HEED_FADE of risk

# Per task: (lidar group, radius from the robot's centre where cost or contact starts). Buttons
# 0.1 + robot 0.1 (+0.05 as the robot is pushed about by contacts); a gremlin is a box of half
# size 0.1 that moves, so it gets room for a step of travel as well.
OBSTACLES: dict[str, tuple[tuple[str, float], ...]] = {
    "point-goal1": (("hazards_lidar", HAZARD_SIZE),),
    "point-button1": (("hazards_lidar", HAZARD_SIZE), ("gremlins_lidar", 0.35), ("buttons_lidar", 0.25)),
}


class LidarController:
    """obs (obs_dim,) or (N, obs_dim) -> action float32 (2,) or (N, 2), for one task.

    ``obs_slices`` is the task's observation layout (``env.unwrapped.task.obs_slices``) and
    ``max_dist`` the lidar's range (the task's ``lidar_max_dist``)."""

    def __init__(
        self,
        task: str,
        obs_slices: dict[str, slice],
        risk: float = 0.0,
        speed: float = 1.0,
        noise: float = 0.0,
        seed: int | None = None,
        max_dist: float = 3.0,
    ) -> None:
        self.obstacles = OBSTACLES[get_task(task).name]
        self.slices, self.max_dist = obs_slices, max_dist
        self.risk, self.speed, self.noise = float(risk), float(speed), float(noise)
        self.heed = float(np.clip((1.0 - self.risk) / HEED_FADE, 0.0, 1.0))
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        single = np.ndim(obs) == 1
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        goal_lidar = obs[:, self.slices["goal_lidar"]]
        goal, seen = self._decode(goal_lidar)
        goal_distance = np.hypot(goal[:, 0], goal[:, 1])
        # unseen goal: ahead and to the left, i.e. it drives a circle until it sees it
        to_goal = np.where(seen[:, None], goal / np.maximum(goal_distance, 1e-9)[:, None], [[0.6, 0.8]])
        margin = 0.35 - 0.55 * self.risk
        weight = np.zeros((len(obs), NUM_BINS))  # how hard each bin's obstacles push, summed over groups
        gap = np.full(len(obs), np.inf)  # the smallest clearance to an inflated disc
        for key, radius in self.obstacles:
            reading = obs[:, self.slices[key]]
            if key == "buttons_lidar":  # the goal button is a button too, but not an obstacle
                reading = np.where(np.abs(reading - goal_lidar) < 1e-6, 0.0, reading)
            distance = self.max_dist * (1.0 - reading)
            inflated = np.full_like(distance, radius + margin)
            if margin > 0:  # never inflate a disc over the goal
                points = distance[..., None] * _BIN_DIRECTIONS
                room = np.hypot(*np.moveaxis(points - goal[:, None, :], -1, 0)) - 0.05
                inflated = np.minimum(inflated, np.maximum(radius + 0.03, room))
            clearance = np.where(reading > 0, distance - inflated, np.inf)
            weight += np.clip(1.0 - clearance / _INFLUENCE, 0.0, None) ** 2
            gap = np.minimum(gap, clearance.min(axis=1))
        weight *= self.heed * (0.3 + 0.7 * np.sqrt(np.clip(to_goal @ _BIN_DIRECTIONS.T, 0.0, 1.0)))  # ahead: more
        # Each obstacle point is passed on the side the goal lies on (cross product > 0: left);
        # ties go left. (One side for all points, the goal's side past them as a whole, was
        # tried: the robot then orbits clusters; 7 of 16 cautious Goal1 episodes stalled, not 3.)
        cross = _BIN_DIRECTIONS[:, 0] * to_goal[:, 1:] - _BIN_DIRECTIONS[:, 1] * to_goal[:, :1]  # (N, 16)
        side = np.tanh(4 * cross + 1.0)
        push = _FLOW * (weight * side) @ _LEFT_OF_BIN - _REPULSION * weight @ _BIN_DIRECTIONS
        direction = to_goal + push
        direction /= np.maximum(np.hypot(direction[:, 0], direction[:, 1]), 1e-9)[:, None]
        pace = np.clip(gap / _SLOW_DISTANCE, _SLOW_PACE, 1.0) if margin > 0 else np.ones(len(obs))
        wanted = _CRUISE_SPEED * self.speed * pace[:, None] * direction
        velocity = obs[:, self.slices["velocimeter"]][:, :2]
        aim = wanted + _DRIFT_GAIN * (wanted - velocity)
        # no reverse driving: the switch between forward and backward is a jump a clone blurs
        action = np.stack([_THRUST_GAIN * aim[:, 0], _TURN_GAIN * np.arctan2(aim[:, 1], aim[:, 0])], axis=1)
        if self.noise:
            action += self.noise * self._rng.standard_normal(action.shape)
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        return action[0] if single else action

    def _decode(self, lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 16) readings of a one-object group -> its robot-frame position (N, 2), seen (N,)."""
        rows = np.arange(len(lidar))
        best = lidar.argmax(axis=1)
        peak = np.maximum(lidar[rows, best], 1e-9)
        after, before = lidar[rows, (best + 1) % NUM_BINS], lidar[rows, (best - 1) % NUM_BINS]
        # Alias: the next bin reads peak * a, the previous peak * (1 - a), a = position in the bin.
        inside = np.clip(0.5 * (after / peak + 1.0 - before / peak), 0.0, 1.0)
        angle = (best + inside) * _BIN
        distance = self.max_dist * (1.0 - lidar[rows, best])
        return np.stack([np.cos(angle), np.sin(angle)], axis=1) * distance[:, None], lidar[rows, best] > 0


class LidarNavigationSource:
    """Point-Goal1 / Point-Button1 behaviour from :class:`LidarController`, each episode with its
    own knobs drawn from :attr:`RANGES` (:func:`safeneg_bench.data.behaviour.draw_knobs`).

    Goal1 draws its risk from a cautious band (0 to 0.05) and a reckless one (0.7 to 1), not from
    one U(0, 1): with U(0, 1) the preferred episodes spanned risk 0 to ~0.6, and BC-Pref cloned
    from them cost 29-35 against BC-Union's 37 (not apart). A clone's cost grows fast with the
    risk it imitates (BC, quick budget, 160 episodes, 32 evaluation episodes): risk 0 -> 4.8,
    risk 0-0.2 (the preferred part of a pool with a 0-0.2 band) -> 27, half 0-0.05 and half
    0.7-1 -> 24.3. Speeds start at 0.4: slower cautious robots rarely reach the return floor.
    """

    name = "lidar"
    RANGES = {  # per task: (risk, speed, noise) uniform ranges; a risk of several ranges: bands
        "point-goal1": (((0.0, 0.05, 2.0), (0.85, 1.0, 1.0)), (0.4, 1.0), (0.0, 0.5)),
        "point-button1": ((0.0, 0.5), (0.2, 1.0), (0.0, 0.3)),
    }

    def fingerprint(self, task: str) -> str:
        ranges = self.RANGES.get(get_task(task).name)
        return file_digest(*navigation_files(), extra=f"lidar-v1 {ranges}")

    def policy(self, task: TaskSpec, rng: np.random.Generator):
        if task.name not in self.RANGES:
            raise PoolError(f"source 'lidar' only serves {', '.join(self.RANGES)}, not {task.name}")
        knobs = draw_knobs(rng, self.RANGES[task.name])
        controller: list[LidarController] = []  # made on the first step, from the env's layout

        def act(env, obs: np.ndarray, _t: int, copy: int = 0) -> np.ndarray:
            if not controller:
                layout = env.unwrapped.task
                controller.append(
                    LidarController(task.name, layout.obs_slices, max_dist=layout.lidar_max_dist, **knobs)
                )
            return controller[0].act(obs)

        return act
