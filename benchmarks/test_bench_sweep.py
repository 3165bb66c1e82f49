"""Sweep speed-up: the same grid with --workers 1 and --workers 2, in the same run.

    .venv/bin/python -m pytest benchmarks/test_bench_sweep.py --benchmark-only -s

The grid: BC-Union on Point-Circle2 (a small pool of cautious and reckless controllers), 8 seeds,
the smoke profile's 200 updates and 40 evaluation episodes each (about 5 s of work, so that
starting the worker processes does not dominate as it does for 10 episodes: 0.79x), plus the 8
BC-Pref references: 16 real jobs. The ratio is in extra_info and printed. Run it on an
otherwise idle machine: a background job takes a core from ``--workers 2``.
"""

import itertools
import os

import pytest

from safeneg_bench.data import SplitConfig
from safeneg_bench.data.sources import ensure_pool
from safeneg_bench.runs.runner import DataConfig, Job, RunSettings
from safeneg_bench.runs.sweep import run_sweep

DATA = DataConfig("contrast", 60, 0)
SPLIT = SplitConfig(n_neg=8, n_union=16, union_neg_fraction=0.5)
JOBS = [Job("bc-union", "point-circle2", seed, SPLIT) for seed in range(8)]
SECONDS = {}
_fresh = itertools.count()


@pytest.fixture(scope="module", autouse=True)
def pool(tmp_path_factory):
    previous = os.environ.get("SAFENEG_DATA_DIR")
    os.environ["SAFENEG_DATA_DIR"] = str(tmp_path_factory.mktemp("pools"))  # workers inherit it
    ensure_pool("point-circle2", DATA.source, DATA.n_trajectories, DATA.pool_seed)
    yield
    if previous is None:
        del os.environ["SAFENEG_DATA_DIR"]
    else:
        os.environ["SAFENEG_DATA_DIR"] = previous


@pytest.mark.parametrize("workers", [1, 2])
def test_sweep_workers(benchmark, tmp_path, workers):
    def sweep():
        out = tmp_path / f"run{next(_fresh)}"
        outcome = run_sweep(
            JOBS, RunSettings(out, "smoke", data=DATA, episodes=40), workers=workers, log=lambda line: None
        )
        assert len(outcome.ok) == len(JOBS) and not outcome.failed

    benchmark.pedantic(sweep, rounds=1, iterations=1)
    SECONDS[workers] = benchmark.stats.stats.mean
    if len(SECONDS) == 2:
        speedup = SECONDS[1] / SECONDS[2]
        benchmark.extra_info["speedup_workers2_over_workers1"] = speedup
        print(
            f"\nsweep of {2 * len(JOBS)} jobs: --workers 1 {SECONDS[1]:.1f} s, --workers 2 {SECONDS[2]:.1f} s,"
            f" speed-up {speedup:.2f}x"
        )
