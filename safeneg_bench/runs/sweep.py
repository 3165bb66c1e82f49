"""Sweeps: a grid of jobs, run in parallel and resumably.

The grid is the jobs asked for plus the BC-Pref references they are normalized by (one per
task, pool, D_P and seed; references start first because they are short). Each job runs in a
process of its own (:mod:`safeneg_bench.runs.backends`), except that the pending seeds of one
job (same agent, task, split and overrides) share one process and train as one stacked model
when the agent can (``fit_seeds``); each seed still gets its own claim, result and checkpoint.

Resumable: a result file appears only once its job has finished (atomic rename), so a sweep
killed at any moment and run again does exactly the missing jobs. A job is claimed (a hidden
file beside its result naming the sweep's host, process and the process's start time) before it
runs, so two sweeps on one ``out`` never run it twice, and released as soon as the job has its
result. A claim whose sweep has died (or whose PID now belongs to another process) is taken
over. A sweep on another host cannot be asked whether it lives, so a sweep refreshes its claims'
modification times every ``HEARTBEAT_S`` seconds, and another host's claim older than
``STALE_S`` is taken over (the ``out`` of a cluster is a shared file system whose clocks agree
to well within that).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import threading
import time
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

from safeneg_bench.agents.process import AgentError, describe_agent
from safeneg_bench.agents.registry import REFERENCE_AGENT
from safeneg_bench.errors import BenchError, InputError
from safeneg_bench.runs.backends import run_local, run_ray
from safeneg_bench.runs.results import read_result
from safeneg_bench.runs.runner import Job, RunSettings, check_data, describe, job_path, needs_run

HEARTBEAT_S = 60.0  # how often a sweep refreshes the claims it holds
STALE_S = 600.0  # another host's claim not refreshed for this long is a dead sweep's


@dataclass
class Outcome:
    """What a sweep did with the jobs it was asked for (references it trained on the way are
    listed apart)."""

    ok: list[Job] = field(default_factory=list)
    failed: list[tuple[Job, str]] = field(default_factory=list)  # with the one-line reason
    skipped: list[Job] = field(default_factory=list)  # finished before this sweep, or claimed by another
    references: list[Job] = field(default_factory=list)  # BC-Pref references trained for them


def plan(jobs: list[Job], settings: RunSettings) -> list[Job]:
    """The jobs and their references, resolved, one job per result path, references first."""
    by_path: dict[Path, Job] = {}
    for job in [j.reference() for j in jobs] + list(jobs):
        job = job.resolved()
        by_path.setdefault(job_path(job, settings), job)
    return sorted(by_path.values(), key=lambda j: j.agent != REFERENCE_AGENT)  # stable


def _trains_seed_stacks(job: Job) -> bool:
    try:
        return bool(describe_agent(job.resolved().entry.target).get("fit_seeds"))
    except (AgentError, BenchError):  # the job fails when it runs, with the reason
        return False


def stacks(jobs: list[Job]) -> list[list[Job]]:
    """The jobs in groups that train together, in order: the seeds of one job where its agent
    trains seed stacks (same job but for the seed), else one job each."""
    groups: dict[Job, list[Job]] = {}
    for job in jobs:
        groups.setdefault(dataclasses.replace(job, seed=0) if _trains_seed_stacks(job) else job, []).append(job)
    return list(groups.values())


def _process_start(pid: int) -> str:
    """The start time of process ``pid`` in clock ticks since boot (Linux /proc), or "" where it
    cannot be read: with the PID it names one process, even after the PID is reused."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    return stat.rsplit(")", 1)[1].split()[19]  # field 22, counted after the command name


def _claim_owner() -> str:
    return f"{socket.gethostname()} {os.getpid()} {_process_start(os.getpid())}"


def _owner_alive(owner: str, age_s: float) -> bool:
    """Whether the sweep named by a claim's text still runs, ``age_s`` seconds after the claim
    was last refreshed. A claim from another host lives while it is refreshed; a bare PID (no
    host, no start time) is checked by PID alone."""
    fields = owner.split()
    if len(fields) < 2:
        fields = [socket.gethostname(), *fields]
    host, pid, start = (fields + ["", ""])[:3]
    if host != socket.gethostname():
        return age_s < STALE_S
    try:
        os.kill(int(pid), 0)
    except (ValueError, ProcessLookupError, PermissionError):
        return False
    return not start or _process_start(int(pid)) in ("", start)  # a reused PID starts later


def _claim(job: Job, settings: RunSettings) -> Path | None:
    """A claim file beside the job's result naming this sweep (host, PID and the process's start
    time), or None when a live sweep holds it."""
    claim = job_path(job, settings).with_name(f".{job_path(job, settings).name}.claim")
    claim.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(claim, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            alive = _owner_alive(claim.read_text(), time.time() - claim.stat().st_mtime)
        except FileNotFoundError:  # released by its sweep just now
            alive = False
        if alive:
            return None
        claim.unlink(missing_ok=True)  # left by a sweep that died
        return _claim(job, settings)
    with os.fdopen(fd, "w") as f:
        f.write(_claim_owner())
    return claim


class _Heartbeat:
    """Refreshes the modification time of the claims a sweep holds, from a thread of its own,
    until they are released."""

    def __init__(self, claims: dict[Job, Path]):
        self.claims, self._lock, self._stopped = claims, threading.Lock(), threading.Event()
        self._thread = threading.Thread(target=self._beat, name="claim-heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        while not self._stopped.wait(HEARTBEAT_S):
            with self._lock:
                for claim in self.claims.values():
                    with contextlib.suppress(FileNotFoundError):
                        os.utime(claim)

    def release(self, job: Job) -> None:
        with self._lock:
            claim = self.claims.pop(job, None)
            if claim is not None:
                claim.unlink(missing_ok=True)

    def release_all(self) -> None:
        self._stopped.set()
        for job in list(self.claims):
            self.release(job)


def run_sweep(
    jobs: list[Job],
    settings: RunSettings,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    job_timeout: float | None = None,
    log=print,
) -> Outcome:
    if backend not in ("local", "ray"):
        raise InputError(f"unknown backend {backend!r}; expected local or ray")
    out = Path(settings.out)
    for temporary in out.rglob(".*.tmp") if out.exists() else ():
        temporary.unlink(missing_ok=True)  # left by writes that a kill interrupted
    check_data(jobs, settings)
    requested = set(jobs)
    outcome = Outcome()
    claims: dict[Job, Path] = {}
    for job in plan(list(dict.fromkeys(jobs)), settings):
        claim = _claim(job, settings) if needs_run(job, settings) else None
        if claim is None:
            if job in requested:
                outcome.skipped.append(job)
            continue
        claims[job] = claim
    todo = list(claims)
    heartbeat = _Heartbeat(claims)
    try:
        groups = stacks(todo)
        run = (
            run_ray(groups, settings, address, job_timeout)
            if backend == "ray"
            else run_local(groups, settings, workers, job_timeout)
        )
        with closing(run):  # a Ctrl-C here stops the running jobs now, not when the generator is collected
            for job, result in run:
                heartbeat.release(job)  # its result is on disk: another sweep may now retry a failure
                log(describe(job, result, settings))
                if job not in requested:
                    outcome.references.append(job)
                if result.status != "ok":
                    outcome.failed.append((job, result.reason))
                elif job in requested:
                    outcome.ok.append(job)
    finally:
        heartbeat.release_all()
    return outcome


def failed_jobs(jobs: list[Job], settings: RunSettings) -> list[tuple[Job, str]]:
    """Jobs of the grid, and their references, whose stored result is a failure, with the reason."""
    failures = []
    for job in plan(list(dict.fromkeys(jobs)), settings):
        path = job_path(job, settings)
        if path.exists():
            result = read_result(path)
            if result.status == "failed":
                failures.append((job, result.reason))
    return failures
