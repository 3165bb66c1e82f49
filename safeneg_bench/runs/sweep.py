"""Sweeps: the grid of jobs, run in parallel and resumably.

Jobs run in one local process pool (``workers`` processes, one torch thread each) or, with
``backend="ray"``, as Ray core tasks on a cluster. The BC-Pref references that the grid needs
(each trained once, and shared by the splits that have the same D_P) start first; every other
job starts as soon as a worker is free, without waiting for its reference, and is normalized
and written by the driver once the reference is on disk, so no worker idles between the two
kinds of job. Both backends write through the same result store.

Resumable: a result file appears only once its job has finished (atomic rename), so a sweep
killed at any moment, even with SIGKILL, and run again does exactly the jobs that have no
finished result, and the temporary files the kill left are removed.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from safeneg_bench.agents.registry import REFERENCE_AGENT, resolve_agent
from safeneg_bench.runs.runner import (Job, RunSettings, check_data, describe, finish_job, job_path, job_state,
                                       needs_run, reference_owners, share_reference, train_job)


@dataclass
class Outcome:
    """What a sweep did with the jobs it was asked for (references it trained on the way are
    listed apart)."""

    ok: list[Job] = field(default_factory=list)
    failed: list[tuple[Job, str]] = field(default_factory=list)  # with the one-line reason
    skipped: list[Job] = field(default_factory=list)  # finished before this sweep
    references: list[Job] = field(default_factory=list)  # BC-Pref references trained for them


def _reference_jobs(jobs: list[Job]) -> list[Job]:
    wanted = {dataclasses.replace(job, agent=REFERENCE_AGENT) for job in jobs}
    return sorted(wanted, key=lambda j: (j.task, str(j.split), j.seed))


def _remove_stale_temporaries(out: Path) -> None:
    # Left by writes that a kill interrupted; they never counted as results.
    if out.exists():
        for temporary in out.rglob(".*.tmp"):
            temporary.unlink(missing_ok=True)


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)


def _train_in_worker(job: Job, settings: RunSettings) -> dict:
    _worker_init()
    return train_job(job, settings)


def _train(jobs: list[Job], settings: RunSettings, workers: int, backend: str, address: str | None):
    """Train the jobs, started in the order given; yield (job, record) as they finish."""
    if not jobs:
        return
    if backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(_train_in_worker)
        pending = {remote.remote(job, settings): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(done[0])
            yield job, ray.get(done[0])
    elif workers <= 1:
        _worker_init()
        for job in jobs:
            yield job, train_job(job, settings)
    else:
        context = multiprocessing.get_context("spawn")  # torch and fork do not mix well
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init) as pool:
            futures = {pool.submit(train_job, job, settings): job for job in jobs}
            for future in as_completed(futures):
                yield futures[future], future.result()


def run_sweep(jobs: list[Job], settings: RunSettings, workers: int = 1, backend: str = "local",
              address: str | None = None, log=print) -> Outcome:
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; expected local or ray")
    for job in jobs:
        resolve_agent(job.agent)  # unknown agents fail before any work
    _remove_stale_temporaries(Path(settings.out))
    pools = check_data(jobs, settings)
    requested = list(dict.fromkeys(jobs))  # keep order, drop repeats
    outcome = Outcome(skipped=[j for j in requested if not needs_run(j, settings)])
    all_references = _reference_jobs(requested)
    owners = reference_owners(all_references, pools, settings)
    references = [j for j in all_references if needs_run(j, settings)]
    trained = [j for j in references if owners[j] == j]
    shared = [j for j in references if owners[j] != j]
    others = [j for j in requested if needs_run(j, settings) and j not in references]
    # A job trains while its reference may still be training; it is normalized and written once
    # the reference is on disk, and its record waits here until then (a kill loses it: it reruns).
    waiting: dict[Job, list[tuple[Job, dict]]] = {}

    def write(job: Job, record: dict) -> None:
        log(describe(job, record, settings))
        if job not in requested:
            outcome.references.append(job)
        if record["status"] == "ok":
            if job in requested:
                outcome.ok.append(job)
        else:
            outcome.failed.append((job, record["reason"]))
        if job.agent == REFERENCE_AGENT:
            for sharer in [j for j in shared if owners[j] == job]:  # same D_P, same BC-Pref
                write(sharer, share_reference(job, sharer, settings))
            for dependent, trained_record in waiting.pop(job, []):
                write(dependent, finish_job(dependent, trained_record, settings))

    for job in shared:
        if owners[job] not in trained:  # its owner finished before this sweep
            write(job, share_reference(owners[job], job, settings))
    # References start first: they are short, and every other result waits for one.
    for job, record in _train(trained + others, settings, workers, backend, address):
        reference = dataclasses.replace(job, agent=REFERENCE_AGENT)
        if job != reference and job_state(reference, settings) is None:
            waiting.setdefault(reference, []).append((job, record))
        else:
            write(job, finish_job(job, record, settings))
    return outcome


def failed_jobs(jobs: list[Job], settings: RunSettings) -> list[tuple[Job, str]]:
    """Jobs of the grid whose stored result is a failure, with the reason."""
    from safeneg_bench.runs.store import read_result

    failures = []
    for job in jobs:
        if job_state(job, settings) == "failed":
            failures.append((job, read_result(job_path(job, settings))["reason"]))
    return failures
