"""Behaviour policies that pools are recorded from, and what their sources share.

- :mod:`.scripted`: navigation controllers that read the simulator's true state;
- :mod:`.lidar`: navigation controllers that read the observation alone;
- the velocity tasks' behaviour is the committed PPO zoo (:mod:`safeneg_bench.data.zoo`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

_PACKAGE = Path(__file__).resolve().parents[2]


def navigation_files() -> list[Path]:
    """The code that decides a navigation pool's behaviour: the tasks and the controllers."""
    return sorted((_PACKAGE / "tasks" / "navigation").glob("*.py")) + sorted(Path(__file__).parent.glob("*.py"))


def file_digest(*paths: Path, extra: str = "") -> str:
    digest = hashlib.sha256(extra.encode())
    for path in paths:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:10]


def draw_knobs(rng: np.random.Generator, ranges: tuple) -> dict[str, float | int]:
    """One episode's controller knobs from (risk, speed, noise) uniform ranges, plus a noise seed.

    The risk is either one range (lo, hi) or several bands, one of them drawn first: bands
    (lo, hi) have equal odds, bands (lo, hi, odds) the odds given. Draw order (band, risk,
    speed, noise, seed) is part of every pool's content: a single range draws no band, as before
    bands existed, and equal odds draw the band as before odds existed."""
    risk, (s0, s1), (n0, n1) = ranges
    if isinstance(risk[0], tuple):
        odds = np.array([band[2] if len(band) > 2 else 1.0 for band in risk], dtype=np.float64)
        pick = rng.integers(len(risk)) if np.all(odds == odds[0]) else rng.choice(len(risk), p=odds / odds.sum())
        risk = risk[pick][:2]
    return dict(
        risk=rng.uniform(*risk), speed=rng.uniform(s0, s1), noise=rng.uniform(n0, n1), seed=int(rng.integers(2**31))
    )
