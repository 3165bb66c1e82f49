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
    x, y = offset_xy[..., 0], offset_xy[..., 1]
    sensor = np.maximum(max_dist - np.hypot(x, y), 0.0)
    sensor *= 1.0 / max_dist
    # egocentric angle in bin units, in [0, NUM_BINS)
    position = np.arctan2(y, x)
    position -= heading[:, None]
    position %= 2 * np.pi
    position *= 1.0 / _BIN_SIZE
    # A bin's weight as a function of the object's position p (bin units) is 1 inside the bin,
    # the alias fraction in the two neighbours and 0 elsewhere: a trapezoid around the bin
    # centre c, clip(1.5 - |p - c|, 0, 1), with |.| the circular distance min(a, 16 - a),
    # a = |p - c| < 16, so that 1.5 - |.| = max(1.5 - a, a - 14.5). This equals Safety-
    # Gymnasium's three writes (bin: 1, next: alias, previous: 1 - alias) up to float rounding.
    a = np.abs(position[..., None] - _CENTRES)
    weight = np.maximum(1.5 - a, a - (NUM_BINS - 1.5), out=a)
    np.maximum(weight, 0.0, out=weight)
    np.minimum(weight, 1.0, out=weight)
    weight *= sensor[..., None]
    return np.maximum.reduceat(weight, group_starts, axis=1)
