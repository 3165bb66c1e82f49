"""How long until a job's processes are ready: forked from the forkserver
(``safeneg_bench.processes``) against spawned as before (``SAFENEG_START_METHOD=spawn``), in the
same run, rounds interleaved so that the machine's load weighs on both alike. The medians and
their ratio are in extra_info and printed.

- An agent's process: started, and its answer to the first message (the class's description)
  read, then stopped: ``AgentProcess`` of BC-Union's class.
- A job process: started, its pool and split loaded, its agent's process started and answering,
  then the job written as failed at the agent's first ``fit`` (``RaisesInFit``) and ended: the
  cost of a job's processes and little else.

    .venv/bin/python -m pytest benchmarks/test_bench_startup.py --benchmark-only -s \\
        --benchmark-columns=median,mean,stddev,rounds
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import numpy as np
import pytest

from safeneg_bench import processes
from safeneg_bench.agents.process import AgentProcess
from safeneg_bench.data import SplitConfig
from safeneg_bench.data.sources import DataConfig, ensure_pool
from safeneg_bench.runs.backends import _local_job_process
from safeneg_bench.runs.results import read_result
from safeneg_bench.runs.runner import Job, RunSettings, job_path

ROUNDS = 5
AGENT = "safeneg_bench.algorithms.bc:BC"
DATA = DataConfig("contrast", 30, 0)
RAISES_IN_FIT = Path(__file__).parents[1] / "tests" / "misbehaving_agents.py"


@pytest.fixture(scope="module", autouse=True)
def pool(tmp_path_factory):
    previous = os.environ.get(processes.DATA_DIR_ENV)
    os.environ[processes.DATA_DIR_ENV] = str(tmp_path_factory.mktemp("pools"))  # job processes inherit it
    ensure_pool("point-circle2", DATA.source, DATA.n_trajectories, DATA.pool_seed)
    yield
    if previous is None:
        del os.environ[processes.DATA_DIR_ENV]
    else:
        os.environ[processes.DATA_DIR_ENV] = previous


@contextlib.contextmanager
def _spawned():
    os.environ[processes.METHOD_ENV] = "spawn"  # read at each start, and passed on to their children
    try:
        yield
    finally:
        del os.environ[processes.METHOD_ENV]


def compare(benchmark, ready, name: str) -> dict:
    """Benchmark ``ready()`` with forked processes; time it spawned between its rounds."""
    spawned_times = []

    def setup():
        with _spawned():
            start = time.perf_counter()
            ready()
            spawned_times.append(time.perf_counter() - start)

    started = time.perf_counter()
    ready()  # the forkserver starts here, once per command
    first = time.perf_counter() - started
    benchmark.pedantic(ready, setup=setup, rounds=ROUNDS, iterations=1)
    forked, spawned = benchmark.stats.stats.median, float(np.median(spawned_times))
    info = {
        "forked_s": round(forked, 3),
        "spawned_s": round(spawned, 3),
        "ratio_spawned_over_forked": round(spawned / forked, 1),
        "first_forked_s": round(first, 3),  # with the forkserver's own start, unless it ran already
    }
    benchmark.extra_info.update(info)
    print(
        f"\n{name}: forked {forked:.3f} s, spawned {spawned:.3f} s (medians of {ROUNDS}),"
        f" {spawned / forked:.1f}x; the first forked one {first:.3f} s"
    )
    return info


def test_agent_process_ready(benchmark):
    def ready():
        with AgentProcess(AGENT) as agent:
            assert agent.info["name"] == "bc"

    compare(benchmark, ready, "an agent's process, started and answering")


def test_job_process_ready(benchmark, tmp_path):
    split = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)
    job = Job(f"{RAISES_IN_FIT}:RaisesInFit", "point-circle2", 0, split).resolved()  # as a sweep plans it
    settings = RunSettings(tmp_path, "smoke", data=DATA)

    def ready():
        process = processes.start(_local_job_process, [job], settings)
        process.join()
        assert "cannot learn" in read_result(job_path(job, settings)).reason

    compare(benchmark, ready, "a job process and its agent's, started and answering")
