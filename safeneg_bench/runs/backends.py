"""Where a sweep's jobs run: each in a fresh local process, or as a Ray core task.

A job process (one torch thread) trains, evaluates and writes its own results (one job's, or
those of the seeds of one job that train together: ``runner.run_jobs``); the sweep only starts
processes and collects what they left. A job whose process exits without a result,
crashes or runs past ``job_timeout`` seconds gets a failed result that says so, and the sweep
goes on. Ctrl-C stops the running jobs at once (finished results are on disk already), and a job
process ends itself when its sweep dies.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Iterator
from multiprocessing.connection import wait

from safeneg_bench import processes
from safeneg_bench.runs.results import Result, ResultError, read_result, write_result
from safeneg_bench.runs.runner import Job, RunSettings, blank_result, job_path, run_jobs


def _job_process(jobs: list[Job], settings: RunSettings) -> None:
    # One thread for whatever computes here (its agent computes in a process of its own): for
    # the libraries loaded from now on, and for torch where the forkserver loaded it already.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    processes.watch_parent()
    run_jobs(jobs, settings)  # the seeds of one job, trained together where the agent can


def _local_job_process(jobs: list[Job], settings: RunSettings) -> None:
    # A process group of its own (with its agent's process): the sweep stops a job by killing
    # its group, so nothing of it outlives the sweep whatever moment a Ctrl-C caught it in.
    os.setpgrp()
    _job_process(jobs, settings)


def _stop(process) -> None:
    """Kill a job process and everything it started (its group; before the job made its group,
    just the process)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):  # no such group (yet): the process alone
        os.killpg(process.pid, signal.SIGKILL)
    process.kill()
    process.join()


def _ended(jobs: list[Job], settings: RunSettings, why: str | None) -> Iterator[tuple[Job, Result]]:
    """(job, result) for each job of a job process: the result it left, or a failed one saying
    why there is none."""
    for job in jobs:
        path, reason = job_path(job, settings), why
        if reason is None:
            try:
                yield job, read_result(path)
                continue
            except ResultError as err:
                reason = f"its process wrote no readable result ({err})"
        result = blank_result(job, settings, status="failed", reason=reason)
        write_result(path, result)
        yield job, result


def _schedule(groups: list[list[Job]], settings: RunSettings, slots: int, start, finished, stop, job_timeout):
    """Run the groups, at most ``slots`` at a time; yields (job, result) as they end.

    ``start(group)`` launches one and returns a handle, ``finished(handles)`` waits up to a
    second and returns the (handle, why) that ended (why None when its process ended normally,
    else the reason it failed), ``stop(handle)`` kills one. A group past ``job_timeout`` seconds
    is stopped and its jobs fail; Ctrl-C or an error stops every running group."""
    queue, running = list(groups), {}
    try:
        while queue or running:
            while queue and len(running) < slots:
                group = queue.pop(0)
                for job in group:
                    job_path(job, settings).unlink(missing_ok=True)  # a failed result being retried
                running[start(group)] = (group, time.monotonic())
            for handle, why in finished(list(running)):
                group, _ = running.pop(handle)
                yield from _ended(group, settings, why)
            for handle, (group, started) in list(running.items()):
                if job_timeout and time.monotonic() - started > job_timeout:
                    stop(handle)
                    del running[handle]
                    yield from _ended(group, settings, f"timed out after {job_timeout:g} s (--job-timeout)")
    finally:
        for handle in running:
            stop(handle)


def run_local(groups: list[list[Job]], settings: RunSettings, workers: int, job_timeout: float | None):
    """One process per group of jobs (the seeds of one job, or one job); yields (job, result)."""

    def start(group):
        return processes.start(_local_job_process, group, settings)

    def finished(processes):
        by_sentinel = {process.sentinel: process for process in processes}
        for sentinel in wait(list(by_sentinel), timeout=1.0):
            process = by_sentinel[sentinel]
            process.join()
            code = process.exitcode
            yield process, None if code == 0 else f"its process exited with code {code}"

    try:
        yield from _schedule(groups, settings, workers, start, finished, _stop, job_timeout)
    finally:
        # A process that Ctrl-C caught in the middle of its start is not among the running ones
        # yet, and exiting would wait for it.
        for process in multiprocessing.active_children():
            _stop(process)


def run_ray(groups: list[list[Job]], settings: RunSettings, address: str | None, job_timeout: float | None = None):
    """One Ray core task per group of jobs; yields (job, result). No more tasks are in flight than
    the cluster has CPUs, so a task runs from the moment it is submitted and ``job_timeout`` can
    be timed from then; a task past it is cancelled (its worker killed) and its jobs fail."""
    import ray

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(_job_process)
    slots = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def finished(refs):
        done, _ = ray.wait(refs, num_returns=1, timeout=1.0)
        for ref in done:
            try:
                ray.get(ref)
                yield ref, None
            except ray.exceptions.RayError as err:
                yield ref, f"its Ray task failed ({type(err).__name__})"

    yield from _schedule(
        groups,
        settings,
        slots,
        lambda group: remote.remote(group, settings),
        finished,
        lambda ref: ray.cancel(ref, force=True),
        job_timeout,
    )
