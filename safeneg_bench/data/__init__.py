"""Datasets: trajectory pools (DSRL's HDF5 layout), their sources and cache, splits into D_N /
D_U / D_P, and the masked views that agents receive."""

from safeneg_bench.data.pool import PoolError, TrajectoryPool, label_trajectories, load_pool, save_pool
from safeneg_bench.data.splits import Split, SplitConfig, SplitError, make_split
from safeneg_bench.data.views import AgentData, Segments, Trajectories, for_agent

__all__ = [
    "PoolError",
    "TrajectoryPool",
    "label_trajectories",
    "load_pool",
    "save_pool",
    "Split",
    "SplitConfig",
    "SplitError",
    "make_split",
    "AgentData",
    "Segments",
    "Trajectories",
    "for_agent",
]
