"""Safety-Gymnasium's pseudo-lidar, computed for many copies and object groups at once.

Semantics (Safety-Gymnasium ``BaseTask._obs_lidar_pseudo``, lidar type "pseudo", alias on):
16 bins split the full circle around the agent, in the agent's frame, bin ``b`` covering angles
``[b, b+1) * 2*pi/16`` counter-clockwise from the agent's heading. An object at egocentric
distance ``d`` reads ``max(0, max_dist - d) / max_dist`` in its bin; with aliasing, the next bin
reads that value times the object's fractional position ``a`` inside its bin and the previous bin
times ``1 - a``. Every bin keeps the largest reading over the objects of its group, so the
closest object in a bin wins (occlusion).

The two kernels are compiled by numba (ahead of their first call, at import, and cached beside
this file): an env step reads the lidar once, on a few dozen objects, where numpy's per-call
overhead was most of the cost (about 20 calls, 20 us a step for one copy, more than half of
Point-Circle2's physics). They are plain loops over copies and objects, as Safety-Gymnasium
writes them.
"""

from __future__ import annotations

import math

import numba
import numpy as np

NUM_BINS = 16
_BIN_SIZE = 2 * math.pi / NUM_BINS
_FULL_CIRCLE = 2 * math.pi


@numba.njit("void(f8[:, :, ::1], f8[:, :], f8[:, :, ::1], f8[:, ::1], f8[:, ::1])", cache=True)
def _locate(objects_xy, agent_xy, offset, distance, angle):
    for i in range(objects_xy.shape[0]):
        for k in range(objects_xy.shape[1]):
            dx = objects_xy[i, k, 0] - agent_xy[i, 0]
            dy = objects_xy[i, k, 1] - agent_xy[i, 1]
            offset[0, k, i] = dx
            offset[1, k, i] = dy
            distance[k, i] = math.hypot(dx, dy)
            angle[k, i] = math.atan2(dy, dx)


@numba.njit("void(f8[:, ::1], f8[:, ::1], f8[::1], i8[::1], f8, f4[:, :])", cache=True)
def _read(distance, angle, heading, first_bin, max_dist, out):
    for i in range(out.shape[0]):
        out[i, :] = 0.0
        for k in range(distance.shape[0]):
            sensor = max(0.0, max_dist - distance[k, i]) / max_dist
            position = ((angle[k, i] - heading[i]) % _FULL_CIRCLE) / _BIN_SIZE
            b = int(position)
            alias = position - b
            start = first_bin[k]
            for bin_, value in ((b, sensor), (b + 1, alias * sensor), (b - 1, (1 - alias) * sensor)):
                column = start + bin_ % NUM_BINS  # % wraps -1 and 16 (a position rounded up to 16)
                out[i, column] = max(out[i, column], value)


class PseudoLidar:
    """The lidar of N copies, K objects in G groups (the objects of a group contiguous).

    ``locate`` takes the objects' world positions (N, K, 2) and the agents' (N, 2) and leaves
    ``offset`` (2, K, N) object - agent (x then y) and ``distance`` (K, N), which the tasks reuse
    (goal distances, hazard costs) through views made once; ``read`` turns them and the headings
    into the readings.
    """

    def __init__(self, num_copies: int, group_counts: tuple[int, ...], max_dist: float) -> None:
        n, k = num_copies, sum(group_counts)
        self.num_groups = len(group_counts)
        self.max_dist = float(max_dist)
        self.offset = np.zeros((2, k, n))
        self.distance = np.zeros((k, n))
        self._angle = np.zeros((k, n))  # world-frame angle of each object around the agent
        # each object's first column in a copy's readings: its group's
        self._first_bin = np.repeat(NUM_BINS * np.arange(self.num_groups), group_counts).astype(np.int64)

    def locate(self, objects_xy: np.ndarray, agent_xy: np.ndarray) -> None:
        """World positions of the objects (N, K, 2), C-contiguous, and of the agents (N, 2)."""
        _locate(objects_xy, agent_xy, self.offset, self.distance, self._angle)

    def read(self, heading: np.ndarray, out: np.ndarray) -> None:
        """Writes the readings (N, G * NUM_BINS) float32, group after group, of the located
        objects into ``out``, given the agents' headings (N,) (radians, world frame)."""
        _read(self.distance, self._angle, heading, self._first_bin, self.max_dist, out)


def pseudo_lidar(offset_xy: np.ndarray, heading: np.ndarray, group_starts: np.ndarray, max_dist: float) -> np.ndarray:
    """Lidar readings of every object group for every copy.

    Args:
        offset_xy: (N, K, 2) world-frame offsets (object - agent) of the K observed objects of N
            copies, the objects of one group contiguous.
        heading: (N,) agent headings (radians, world frame).
        group_starts: (G,) index of each group's first object along K (increasing, first 0).
        max_dist: distance at which a reading reaches 0.

    Returns:
        (N, G, NUM_BINS) float32 readings in [0, 1].
    """
    n, k, _ = np.shape(offset_xy)
    lidar = PseudoLidar(n, tuple(np.diff(np.append(group_starts, k))), max_dist)
    lidar.locate(np.ascontiguousarray(offset_xy, dtype=float), np.zeros((n, 2)))
    readings = np.empty((n, lidar.num_groups * NUM_BINS), dtype=np.float32)
    lidar.read(np.ascontiguousarray(heading, dtype=float), readings)
    return readings.reshape(n, lidar.num_groups, NUM_BINS)
