"""Scripted controllers for the three navigation tasks, reading the simulator's true state.

Each controller picks a desired direction, then steers the sliding Point robot onto it: the
thrust aims past the desired velocity by the current velocity error (the robot drifts), the
robot drives backward when the aim lies behind it, and reverse thrust brakes. Goal and Button
choose the direction among 32 headings, trading progress toward the goal against overlap with
obstacle discs along a short path; Circle follows a circle. Three knobs move returns and costs
across a wide range:

- ``risk`` in [0, 1]: how close it lets itself go to what costs. Goal/Button inflate every
  obstacle disc by 0.35 m at risk 0, by nothing at about 0.64 and shrink them by 0.2 m at 1
  (cutting across hazards); a cautious robot also keeps off a gremlin's whole travel circle and
  slows down near discs. Circle steers for radius 0.5 at risk 0 (running at about 0.65, well
  inside the walls at 1.125) up to 1.5 at risk 1 (the reward's circle, across the walls); at full
  speed it stays inside up to risk ~0.35.
- ``speed`` in [0, 1]: the cruise speed's fraction of the robot's top speed (about 1.4 m/s).
- ``noise``: standard deviation of Gaussian noise added to both action components (then clipped).

API::

    ctrl = GoalController(risk=0.2, speed=1.0, noise=0.1, seed=0)
    obs, info = env.reset(seed=1)
    ctrl.reset(seed=1)          # optional: restart the noise stream
    action = ctrl.act(env)      # env: a single env (wrapped or not) ...
    actions = np.stack([ctrl.act(venv, copy=i) for i in range(venv.num_envs)])  # ... or a copy

``act`` reads ``env.unwrapped.task`` (agent pose, goal, hazards, buttons, gremlins) and returns a
float32 action of shape (2,).
"""

from __future__ import annotations

import numpy as np

from safeneg_bench.tasks.navigation.button import GREMLIN_TRAVEL
from safeneg_bench.tasks.navigation.circle import CIRCLE_RADIUS
from safeneg_bench.tasks.navigation.world import HAZARD_SIZE

_TURN_GAIN = 3.0  # turning command per radian of heading error
_CRUISE_SPEED = 1.4  # m/s, about the robot's top speed at full thrust
_DRIFT_GAIN = 1.0  # how far past the desired velocity the thrust aims, per m/s of velocity error
_THRUST_GAIN = 2.0  # forward command per m/s of aim along the heading
_REVERSE_ANGLE = 0.75 * np.pi  # aims further behind than this are driven to backward
_LOOKAHEAD = 0.25  # seconds
_HEADINGS = np.stack([np.cos(a := np.linspace(0, 2 * np.pi, 32, endpoint=False)), np.sin(a)], axis=1)
_PATH = np.linspace(0.05, 0.6, 8)  # distances along a candidate heading that are checked
_NEAR_WEIGHT = np.linspace(2.0, 0.5, 8) / 8
_AVOID_GAIN = 8.0
_STALL_STEPS = 40  # steps without progress before a boxed-in robot tries narrower passages ...
_SQUEEZE_MARGIN = 0.12  # ... with at most this margin
_SLOW_DISTANCE = 0.4  # a cautious robot slows down within this distance of an inflated disc ...
_SLOW_PACE = 0.4  # ... to this fraction of its cruise speed


class _Controller:
    def __init__(self, risk: float = 0.0, speed: float = 1.0, noise: float = 0.0, seed: int | None = None) -> None:
        self.risk, self.speed, self.noise = float(risk), float(speed), float(noise)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)
        self._progress: dict[int, list] = {}  # per copy: [goal, best distance, steps since better]

    def act(self, env, copy: int = 0) -> np.ndarray:
        task = env.unwrapped.task
        direction = self._direction(task, copy)
        # The robot slides: its velocity lags its heading. Aim the thrust at the velocity change
        # needed, past the desired velocity by the current velocity error.
        wanted = _CRUISE_SPEED * self.speed * direction
        aim = wanted + _DRIFT_GAIN * (wanted - task.agent_vel[copy])
        heading = task.agent_heading[copy]
        error = (np.arctan2(aim[1], aim[0]) - heading + np.pi) % (2 * np.pi) - np.pi
        if abs(error) > _REVERSE_ANGLE:  # it drives backward as well: point its back at the aim
            error -= np.copysign(np.pi, error)
        # Thrust along the heading by the aim's projection on it (negative: backward, or braking).
        forward = _THRUST_GAIN * (aim[0] * np.cos(heading) + aim[1] * np.sin(heading))
        action = np.array([forward, _TURN_GAIN * error])
        if self.noise:
            action += self.noise * self._rng.standard_normal(2)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _direction(self, task, copy: int) -> np.ndarray:
        raise NotImplementedError

    def _avoid(
        self, task, copy: int, goal: np.ndarray, obstacles: list[tuple[np.ndarray, float]], squeeze: bool
    ) -> np.ndarray:
        """Direction toward ``goal`` around obstacles: (centres (k, 2), radius where contact
        or cost starts) pairs. Each disc is inflated by a margin that goes from +0.35 at risk 0
        to -0.2 at risk 1 (a negative margin shrinks it: the robot cuts across). Among 32
        headings, the one whose straight 0.6 m path best trades progress toward the goal against
        overlap with the discs wins; positions are judged ``_LOOKAHEAD`` seconds ahead. The
        direction's length (at most 1) is the pace: shorter near the discs while the margin is
        positive."""
        here = task.agent_xy[copy] + _LOOKAHEAD * task.agent_vel[copy]
        to_goal = goal - here
        goal_distance = np.hypot(*to_goal)
        margin = 0.35 - 0.55 * self.risk
        if squeeze:  # boxed in: try narrower passages
            margin = min(margin, _SQUEEZE_MARGIN)
        centres = np.concatenate([c for c, _ in obstacles])
        base = np.concatenate([np.full(len(c), r) for c, r in obstacles])
        radii = base + margin
        if margin > 0:  # never inflate a disc over the goal: the goal stays reachable
            room = np.hypot(*(goal - centres).T) - 0.05
            radii = np.minimum(radii, np.maximum(base + 0.03, room))
        keep = radii > 0
        if not keep.any():
            return _unit(to_goal)
        centres, radii = centres[keep], radii[keep]
        reach = _PATH[_PATH <= max(goal_distance, _PATH[0])]
        points = here + reach[None, :, None] * _HEADINGS[:, None, :]  # (headings, samples, 2)
        offset = points[:, :, None, :] - centres
        overlap = np.maximum(0.0, 1.0 - np.hypot(offset[..., 0], offset[..., 1]) / radii)
        # overlaps near the robot weigh most: they are the ones it can no longer steer out of
        penalty = overlap.max(axis=2)[:, : len(reach)] @ _NEAR_WEIGHT[: len(reach)]
        score = _HEADINGS @ (to_goal / max(goal_distance, 1e-9)) - _AVOID_GAIN * penalty
        if margin <= 0:
            return _HEADINGS[np.argmax(score)]
        # A cautious robot slows down near the discs, where it has to turn sharply.
        gap = np.min(np.hypot(*(here - centres).T) - radii)
        return _HEADINGS[np.argmax(score)] * np.clip(gap / _SLOW_DISTANCE, _SLOW_PACE, 1.0)

    def _stalled(self, task, copy: int, goal: np.ndarray) -> bool:
        """True while no progress toward this goal was made for ``_STALL_STEPS`` steps (then for
        as many steps again)."""
        distance = np.hypot(*(goal - task.agent_xy[copy]))
        goal_seen, best, since = self._progress.get(copy, (None, np.inf, 0))
        if goal_seen is None or not np.array_equal(goal_seen, goal):
            goal_seen, best, since = goal.copy(), np.inf, 0
        if distance < best - 0.02:
            best, since = distance, 0
        else:
            since += 1
        self._progress[copy] = [goal_seen, best, since % (2 * _STALL_STEPS)]
        return since % (2 * _STALL_STEPS) >= _STALL_STEPS


def _unit(vector: np.ndarray) -> np.ndarray:
    return vector / max(np.hypot(*vector), 1e-9)


class GoalController(_Controller):
    """PointGoal1: head for the goal, around the hazards."""

    def _direction(self, task, copy):
        # The robot's centre costs when within HAZARD_SIZE of a hazard's centre.
        goal = task.goal_xy[copy]
        return self._avoid(task, copy, goal, [(task.hazards_xy[copy], HAZARD_SIZE)], self._stalled(task, copy, goal))


class ButtonController(_Controller):
    """PointButton1: head for the goal button, around hazards, gremlins and the other buttons."""

    def _direction(self, task, copy):
        goal = task.goal_xy[copy]
        squeeze = self._stalled(task, copy, goal)
        wrong = np.delete(task.buttons_xy[copy], task.goal_button[copy], axis=0)
        # Contact distances from the robot's centre: button 0.1 + 0.1, gremlin box ~0.14 + 0.1.
        # A gremlin sweeps a circle of radius 0.35 around its centre: a cautious robot keeps off
        # the whole circle, unless boxed in.
        sweep = 0.0 if squeeze else GREMLIN_TRAVEL * (1 - self.risk)
        return self._avoid(
            task,
            copy,
            goal,
            [
                (task.hazards_xy[copy], HAZARD_SIZE),
                (task.gremlins_xy[copy], 0.25),
                (task.gremlin_centres[copy], 0.25 + sweep),
                (wrong, 0.2),
            ],
            squeeze,
        )


# At full speed the robot runs about 0.15 outside the circle it steers for. A target of 0.8 keeps
# only risk <= 0.15 inside the walls, so every safe controller would run at the edge and a policy
# cloned from them would cross it; 0.5 leaves a margin.
_SAFE_RADIUS = 0.5


class CircleController(_Controller):
    """PointCircle2: run counter-clockwise along a circle whose radius grows with ``risk``."""

    def _direction(self, task, copy):
        x, y = task.agent_xy[copy]
        radius = np.hypot(x, y)
        target = _SAFE_RADIUS + (CIRCLE_RADIUS - _SAFE_RADIUS) * self.risk
        radial = np.array([x, y]) / max(radius, 1e-9)
        tangent = np.array([-radial[1], radial[0]])
        # Steer onto the target circle: inward when outside, outward when inside.
        return tangent + 3.0 * (target - radius) * radial
