"""Claims on jobs, so that sweeps can share a result store.

A sweep claims a job before it runs it: a hidden file beside the job's result
(``.seed<N>.json.claim``, created exclusively) naming the sweep's host, process and the
process's start time. A job whose claim names a live sweep is skipped; a claim whose sweep has
died (or whose PID now belongs to another process) is taken over. A sweep on another host cannot
be asked whether it lives, so a sweep refreshes its claims' modification times every
``HEARTBEAT_S`` seconds (:class:`Heartbeat`), and another host's claim older than ``STALE_S`` is
taken over (the ``out`` of a cluster is a shared file system whose clocks agree to well within
that).
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from pathlib import Path

from safeneg_bench.runs.runner import Job, RunSettings, job_path

HEARTBEAT_S = 60.0  # how often a sweep refreshes the claims it holds
STALE_S = 600.0  # another host's claim not refreshed for this long is a dead sweep's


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


def claim_job(job: Job, settings: RunSettings) -> Path | None:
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
        return claim_job(job, settings)
    with os.fdopen(fd, "w") as f:
        f.write(_claim_owner())
    return claim


class Heartbeat:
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
