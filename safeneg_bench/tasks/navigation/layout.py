"""Random layouts with keepouts, as Safety-Gymnasium samples them.

Semantics (Safety-Gymnasium ``utils/random_generator.py``): objects are placed one after the
other in a fixed order (the agent first, then the task's objects in the order the task adds them);
each draws a uniform point in the placement area shrunk by its own keepout, and is redrawn (up
to 100 times) while it lies closer than ``keepout_a + keepout_b`` to an object already placed;
when an object cannot be placed the whole layout is redrawn (up to 10,000 times). A new goal is
drawn the same way against the objects' current positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class ResamplingError(RuntimeError):
    """No layout (or goal position) satisfying the keepouts was found."""


@dataclass(frozen=True)
class Placement:
    """``count`` objects named ``name``, each keeping ``keepout`` free around it.

    ``area`` is (xmin, ymin, xmax, ymax) or None for the task's extents; ``fixed`` lists explicit
    locations (Safety-Gymnasium's ``locations``), which are used as they are.
    """

    name: str
    count: int
    keepout: float
    area: tuple[float, float, float, float] | None = None
    fixed: tuple[tuple[float, float], ...] = ()


_TRIES = 100  # draws per object before the whole layout is redrawn (Safety-Gymnasium's numbers)
_LAYOUT_TRIES = 10_000
_BATCH = 32  # layout attempts drawn side by side
_FIRST_CHUNK = 8


def _candidates(
    rng: np.random.Generator, area: tuple[float, float, float, float], keepout: float, shape: tuple[int, ...]
) -> np.ndarray:
    """Uniform draws of shape ``shape + (2,)`` in ``area`` shrunk by ``keepout``."""
    xmin, ymin, xmax, ymax = area
    return rng.uniform((xmin + keepout, ymin + keepout), (xmax - keepout, ymax - keepout), (*shape, 2))


def _free(candidates: np.ndarray, keepout: float, placed_xy: np.ndarray, placed_keepout: np.ndarray) -> np.ndarray:
    """(..., tries) whether each candidate (..., tries, 2) is clear of the placed (..., k, 2)."""
    offset = candidates[..., :, None, :] - placed_xy[..., None, :, :]
    offset *= offset
    return np.all(offset.sum(axis=-1) >= (placed_keepout + keepout) ** 2, axis=-1)


def _place(rng, area, keepout, placed_xy, placed_keepout) -> tuple[np.ndarray, np.ndarray]:
    """For each attempt (first axis of ``placed_xy``), the first valid of ``_TRIES`` draws and
    whether there was one. The draws come in two chunks, the second only where the first had no
    valid draw: the first valid of 100 draws is the first valid of the first 8, else of the rest."""
    attempts = len(placed_xy)
    xy = np.zeros((attempts, 2))
    found = np.zeros(attempts, dtype=bool)
    todo = np.arange(attempts)
    for tries in (_FIRST_CHUNK, _TRIES - _FIRST_CHUNK):
        candidates = _candidates(rng, area, keepout, (len(todo), tries))
        free = _free(candidates, keepout, placed_xy[todo], placed_keepout)
        first = np.argmax(free, axis=1)
        ok = free[np.arange(len(todo)), first]
        xy[todo[ok]] = candidates[np.flatnonzero(ok), first[ok]]
        found[todo[ok]] = True
        todo = todo[~ok]
        if not len(todo):
            break
    return xy, found


def sample_layout(
    rng: np.random.Generator, extents: tuple[float, float, float, float], placements: list[Placement]
) -> dict[str, np.ndarray]:
    """Positions (count, 2) for every placement name.

    Runs batches of independent layout attempts side by side and keeps the first that succeeds;
    within an attempt, each object takes the first valid one of its ``_TRIES`` draws. Both are
    the same distribution as Safety-Gymnasium's one-draw-at-a-time loops, only vectorized."""
    total = sum(p.count for p in placements)
    keepouts = np.concatenate([np.full(p.count, p.keepout) for p in placements])
    bounds = np.cumsum([0] + [p.count for p in placements])
    attempts = 0
    while attempts < _LAYOUT_TRIES:
        batch = 2 if attempts == 0 else _BATCH  # sparse layouts succeed at once: start small
        attempts += batch
        xy = np.zeros((batch, total, 2))
        alive = np.arange(batch)  # attempts still going, in order
        k = 0
        for p in placements:
            for i in range(p.count):
                if i < len(p.fixed):
                    xy[alive, k] = p.fixed[i]
                else:
                    placed, found = _place(rng, p.area or extents, p.keepout, xy[alive, :k], keepouts[:k])
                    xy[alive, k] = placed
                    alive = alive[found]
                k += 1
                if not len(alive):
                    break
            if not len(alive):
                break
        if len(alive):
            best = xy[alive[0]]
            return {p.name: best[a:b] for p, a, b in zip(placements, bounds[:-1], bounds[1:])}
    raise ResamplingError("failed to sample a layout satisfying the keepouts")


def sample_goal(
    rng: np.random.Generator,
    extents: tuple[float, float, float, float],
    keepout: float,
    others_xy: np.ndarray,
    others_keepout: np.ndarray,
) -> np.ndarray:
    """A new goal position clear of the other objects' current positions."""
    for _ in range(_LAYOUT_TRIES // _TRIES):
        xy, found = _place(rng, extents, keepout, others_xy[None], others_keepout)
        if found[0]:
            return xy[0]
    raise ResamplingError("failed to sample a goal position")
