"""Safety-Gymnasium's pseudo-lidar, computed for many copies and object groups at once.

Semantics (Safety-Gymnasium ``BaseTask._obs_lidar_pseudo``, lidar type "pseudo", alias on):
16 bins split the full circle around the agent, in the agent's frame, bin ``b`` covering angles
``[b, b+1) * 2*pi/16`` counter-clockwise from the agent's heading. An object at egocentric
distance ``d`` reads ``max(0, max_dist - d) / max_dist`` in its bin; with aliasing, the next bin
reads that value times the object's fractional position ``a`` inside its bin and the previous bin
times ``1 - a``. Every bin keeps the largest reading over the objects of its group, so the
closest object in a bin wins (occlusion).
"""

from __future__ import annotations

import numpy as np

NUM_BINS = 16
_BIN_SIZE = 2 * np.pi / NUM_BINS
_CENTRES = np.arange(NUM_BINS) + 0.5
# The constants of PseudoLidar.read as 0-d arrays: a Python float operand costs numpy a
# conversion per call, about half as much again as the call itself on these small arrays.
_ZERO, _INNER, _WRAP = np.array(0.0), np.array(1.5), np.array(NUM_BINS - 1.5)
_FULL_CIRCLE, _PER_BIN = np.array(2 * np.pi), np.array(1.0 / _BIN_SIZE)


class PseudoLidar:
    """The lidar of N copies, K objects in G groups (the objects of a group contiguous).

    An env step reads it once, on arrays of a few dozen to a few thousand values, so numpy's
    per-call overhead is most of its cost: every buffer and view is made here, once, and each
    step's numpy calls write into them (``out=``). ``locate`` takes the objects' and the agents'
    positions and leaves ``offset`` (2, K, N) object - agent (x then y) and ``distance`` (K, N)
    for the tasks to reuse; ``read`` turns them and the headings into the readings.

    The arrays are laid out objects first (K, N) and (K, N, 16): a group's objects are then one
    contiguous block, which numpy merges on its quick path for contiguous operands (views
    strided across copies cost 3-4 times as much per call, at any N).
    """

    def __init__(self, num_copies: int, group_counts: tuple[int, ...], max_dist: float) -> None:
        n, k = num_copies, sum(group_counts)
        self.num_groups = len(group_counts)
        self._max_dist, self._per_max_dist = np.array(max_dist), np.array(1.0 / max_dist)
        self.offset = np.zeros((2, k, n))
        self.distance = np.zeros((k, n))
        self._x, self._y = self.offset
        self._angle = np.zeros((k, n))  # world-frame angle of each object around the agent
        self._sensor = np.zeros((k, n))
        self._position = np.zeros((k, n))
        self._sensor_bins, self._position_bins = self._sensor[..., None], self._position[..., None]
        self._weight = np.zeros((k, n, NUM_BINS))
        self._spare = np.zeros((k, n, NUM_BINS))
        # the clip's bounds as arrays: numpy's maximum and minimum against a scalar skip their
        # vectorized loops (about 3 times slower at 16 copies)
        self._zeros, self._ones = np.zeros((k, n, NUM_BINS)), np.ones((k, n, NUM_BINS))
        # Each group's maximum over its objects ends in row g of the weights, so that their first
        # G rows are the readings: halving merges (each folds the back half of what is left into
        # the front half; an odd count's middle row waits for the next), the last one written to
        # row g, and a group of one object moved there (the maximum of its row with itself).
        # np.maximum.reduceat does it in one call, but 3-4 times slower at 16 copies.
        self._merges = []
        for g, (start, count) in enumerate(zip(np.cumsum((0, *group_counts[:-1])), group_counts)):
            result = self._weight[g : g + 1]
            if count == 1 and start != g:
                row = self._weight[start : start + 1]
                self._merges.append((row, row, result))
            while count > 1:
                half = (count + 1) // 2
                front = self._weight[start : start + count - half]
                back = self._weight[start + half : start + count]
                self._merges.append((front, back, result if count == 2 else front))
                count = half
        self._readings = self._weight[: self.num_groups].transpose(1, 0, 2)  # (N, G, 16)

    def locate(self, objects_xy: np.ndarray, agent_xy: np.ndarray) -> None:
        """World positions of the objects (2, K, N) and of the agents (2, 1, N)."""
        np.subtract(objects_xy, agent_xy, out=self.offset)
        np.hypot(self._x, self._y, out=self.distance)
        np.arctan2(self._y, self._x, out=self._angle)

    def read(self, heading: np.ndarray, out: np.ndarray) -> None:
        """Writes the readings (N, G * NUM_BINS), group after group, of the located objects into
        ``out``, given the agents' headings (N,) (radians, world frame)."""
        sensor = np.subtract(self._max_dist, self.distance, out=self._sensor)
        np.maximum(sensor, _ZERO, out=sensor)
        sensor *= self._per_max_dist
        # egocentric angle in bin units, in [0, NUM_BINS)
        position = np.subtract(self._angle, heading, out=self._position)
        position %= _FULL_CIRCLE
        position *= _PER_BIN
        # A bin's weight as a function of the object's position p (bin units) is 1 inside the
        # bin, the alias fraction in the two neighbours and 0 elsewhere: a trapezoid around the
        # bin centre c, clip(1.5 - |p - c|, 0, 1), with |.| the circular distance min(a, 16 - a),
        # a = |p - c| < 16, so that 1.5 - |.| = max(1.5 - a, a - 14.5). This equals Safety-
        # Gymnasium's three writes (bin: 1, next: alias, previous: 1 - alias) up to float rounding.
        a = np.subtract(self._position_bins, _CENTRES, out=self._weight)
        np.abs(a, out=a)
        inner = np.subtract(_INNER, a, out=self._spare)
        np.subtract(a, _WRAP, out=a)
        weight = np.maximum(inner, a, out=a)
        np.maximum(weight, self._zeros, out=weight)
        np.minimum(weight, self._ones, out=weight)
        weight *= self._sensor_bins
        for front, back, merged in self._merges:
            np.maximum(front, back, out=merged)
        out.reshape(self._readings.shape)[...] = self._readings


def pseudo_lidar(offset_xy: np.ndarray, heading: np.ndarray, group_starts: np.ndarray, max_dist: float) -> np.ndarray:
    """Lidar readings of every object group for every copy.

    Args:
        offset_xy: (N, K, 2) world-frame offsets (object - agent) of the K observed objects of N
            copies, the objects of one group contiguous.
        heading: (N,) agent headings (radians, world frame).
        group_starts: (G,) index of each group's first object along K (increasing, first 0).
        max_dist: distance at which a reading reaches 0.

    Returns:
        (N, G, NUM_BINS) float64 readings in [0, 1].
    """
    n, k, _ = np.shape(offset_xy)
    lidar = PseudoLidar(n, tuple(np.diff(np.append(group_starts, k))), max_dist)
    lidar.locate(np.transpose(offset_xy, (2, 1, 0)), np.zeros((2, 1, n)))
    readings = np.empty((n, lidar.num_groups * NUM_BINS))
    lidar.read(heading, readings)
    return readings.reshape(n, lidar.num_groups, NUM_BINS)
