"""Sweeps: a grid of jobs, run in parallel and resumably.

The grid is a plan (:mod:`safeneg_bench.runs.plan`): the jobs asked for plus the BC-Pref
references they are normalized by (one per task, pool, D_P and seed; references start first
because they are short), each agent resolved once. Each job runs in a
process of its own (:mod:`safeneg_bench.runs.backends`), except that the pending seeds of one
job (same agent, task, split and overrides) share one process and train as one stacked model
when the agent can (``fit_seeds``); each seed still gets its own claim, result and checkpoint.

Resumable: a result file appears only once its job has finished (atomic rename), so a sweep
killed at any moment and run again does exactly the missing jobs. A job is claimed before it
runs (:mod:`safeneg_bench.runs.claims`), so two sweeps on one ``out`` never run it twice, and
released as soon as the job has its result.
"""

from __future__ import annotations

import dataclasses
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

from safeneg_bench.errors import InputError
from safeneg_bench.runs.backends import run_local, run_ray
from safeneg_bench.runs.claims import Heartbeat, claim_job
from safeneg_bench.runs.plan import Plan, plan_jobs
from safeneg_bench.runs.results import read_result
from safeneg_bench.runs.runner import Job, RunSettings, check_data, describe, needs_run


@dataclass
class Outcome:
    """What a sweep did with the jobs it was asked for (references it trained on the way are
    listed apart)."""

    ok: list[Job] = field(default_factory=list)
    failed: list[tuple[Job, str]] = field(default_factory=list)  # with the one-line reason
    skipped: list[Job] = field(default_factory=list)  # finished before this sweep, or claimed by another
    references: list[Job] = field(default_factory=list)  # BC-Pref references trained for them


def stacks(plan: Plan, jobs: list[Job]) -> list[list[Job]]:
    """The jobs in groups that train together, in order: the seeds of one job where its agent
    trains seed stacks (same job but for the seed), else one job each."""
    stacking = {planned.job for planned in plan.jobs if planned.stacks_seeds}
    groups: dict[Job, list[Job]] = {}
    for job in jobs:
        groups.setdefault(dataclasses.replace(job, seed=0) if job in stacking else job, []).append(job)
    return list(groups.values())


def run_sweep(jobs: list[Job], settings: RunSettings, **options) -> Outcome:
    """Run jobs given one by one (their agents resolved here, once per name): :func:`run_plan`
    of their plan."""
    return run_plan(plan_jobs(jobs, settings), **options)


def run_plan(
    plan: Plan,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    job_timeout: float | None = None,
    log=print,
) -> Outcome:
    if backend not in ("local", "ray"):
        raise InputError(f"unknown backend {backend!r}; expected local or ray")
    settings = plan.settings
    out = Path(settings.out)
    for temporary in out.rglob(".*.tmp") if out.exists() else ():
        temporary.unlink(missing_ok=True)  # left by writes that a kill interrupted
    check_data(plan.requested, settings)
    requested = set(plan.requested)
    outcome = Outcome()
    claims: dict[Job, Path] = {}
    for planned in plan.jobs:
        job = planned.job
        claim = claim_job(job, settings) if needs_run(job, settings) else None
        if claim is None:
            if planned.requested:
                outcome.skipped.append(job)
            continue
        claims[job] = claim
    todo = list(claims)
    heartbeat = Heartbeat(claims)
    try:
        groups = stacks(plan, todo)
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


def failed_jobs(plan: Plan) -> list[tuple[Job, str]]:
    """Jobs of the plan, references included, whose stored result is a failure, with the reason."""
    failures = []
    for planned in plan.jobs:
        if planned.path.exists():
            result = read_result(planned.path)
            if result.status == "failed":
                failures.append((planned.job, result.reason))
    return failures
