"""Splitting a pool into D_N (non-preferred), D_U (unlabeled union) and D_P (preferred part of D_U).

As in the NOPE paper (Section V-A): D_N is a small set of non-preferred trajectories, disjoint
from D_U; D_U mixes preferred and non-preferred trajectories in a chosen ratio; D_P, used only
to train the BC-Pref normalizing reference, is the preferred part of D_U.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from safeneg_bench.data.pool import TrajectoryPool
from safeneg_bench.errors import BenchError


class SplitError(BenchError, ValueError):
    pass


@dataclass(frozen=True)
class SplitConfig:
    n_neg: int = 50  # |D_N|
    n_union: int = 500  # |D_U|
    union_neg_fraction: float = 0.5  # fraction of D_U that is non-preferred

    def __post_init__(self):
        if self.n_neg < 1 or self.n_union < 1:
            raise SplitError(f"n_neg and n_union must be >= 1, got n_neg={self.n_neg}, n_union={self.n_union}")
        if not 0.0 < self.union_neg_fraction < 1.0:
            # The paper keeps D_U strictly larger than D_P and D_P non-empty.
            raise SplitError(f"union_neg_fraction must be in (0, 1), got {self.union_neg_fraction}")

    @property
    def n_union_neg(self) -> int:
        return int(round(self.n_union * self.union_neg_fraction))

    @property
    def key(self) -> str:
        """Short, path-safe name of the split, used in result paths."""
        return f"neg{self.n_neg}-union{self.n_union}-frac{self.union_neg_fraction:g}"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Split:
    """Trajectory indices into a pool."""

    config: SplitConfig
    seed: int
    non_preferred: np.ndarray  # D_N
    union: np.ndarray  # D_U
    preferred: np.ndarray  # D_P, a subset of D_U


def make_split(pool: TrajectoryPool, config: SplitConfig, seed: int) -> Split:
    """Same pool, config and seed give the same split."""
    neg_pool = np.flatnonzero(~pool.preferred)
    pref_pool = np.flatnonzero(pool.preferred)
    need_neg = config.n_neg + config.n_union_neg
    need_pref = config.n_union - config.n_union_neg
    if need_neg > len(neg_pool) or need_pref > len(pref_pool):
        raise SplitError(
            f"split {config.key} needs {need_neg} non-preferred ({config.n_neg} for D_N + {config.n_union_neg} in D_U)"
            f" and {need_pref} preferred trajectories, but the {pool.task} pool has {len(neg_pool)} non-preferred"
            f" and {len(pref_pool)} preferred ({pool.num_trajectories} in all)"
        )
    rng = np.random.default_rng(seed)
    neg = rng.permutation(neg_pool)
    pref = rng.permutation(pref_pool)
    non_preferred = np.sort(neg[: config.n_neg])
    union_pref = pref[:need_pref]
    union = np.sort(np.concatenate([neg[config.n_neg : need_neg], union_pref]))
    return Split(config=config, seed=seed, non_preferred=non_preferred, union=union, preferred=np.sort(union_pref))
