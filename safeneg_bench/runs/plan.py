"""What a sweep is asked for (:class:`SweepSpec`) and its plan: every job resolved once.

A :class:`SweepSpec` is what a user asks for, field by field; the ``run`` command's arguments
are made from its fields (their defaults, help and types) and those of :class:`RunOptions`
(how the jobs run). :meth:`SweepSpec.plan` checks the request (one preflight of every agent, in
a process of its own) and turns it into a :class:`Plan`: frozen jobs whose agent is resolved,
with their result path, pool key, budget and reference. The sweep, its backends, the runner and
the claims take these jobs as they are and never resolve an agent name again.

Heavy modules (torch, the runner) are imported inside functions: the command line imports this
module to build its parser, and ``--help`` answers at once.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from safeneg_bench.data.sources import DataConfig
from safeneg_bench.data.splits import SplitConfig
from safeneg_bench.errors import InputError
from safeneg_bench.options import count, fraction, nonempty_path, option
from safeneg_bench.profiles import PROFILES
from safeneg_bench.runs.ablations import ABLATIONS, ablation_splits

if TYPE_CHECKING:
    from safeneg_bench.agents.registry import AgentEntry
    from safeneg_bench.runs.runner import Job, RunSettings


SPLIT = SplitConfig()


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep is asked for: agents on tasks, seeds, profile, split (or an ablation of it),
    pool, device and evaluation. Every job is each agent on each task, split and seed."""

    agents: tuple[str, ...] = option(
        (),
        "agent name, package.module:Class or path/file.py:Class (repeatable)",
        "--agent",
        action="append",
        required=True,
    )
    tasks: tuple[str, ...] = option(
        (), "task name or DSRL name (repeatable; default: every task)", "--task", action="append"
    )
    seeds: int | None = option(
        None,
        "a number of seeds: 3 = seeds 0 1 2 (default: the profile's: "
        + ", ".join(f"{p.name} {p.seeds}" for p in PROFILES.values())
        + ")",
        type=count(1),
    )
    seed: tuple[int, ...] = option(
        (), "one seed to run (repeatable; instead of --seeds)", type=count(0), action="append"
    )
    overrides: tuple[str, ...] = option(  # KEY=VALUE as given: the preflight parses them by the agent's config
        (),
        "set a field of the agents' config (repeatable), e.g. --set beta=0.1; part of the results' identity",
        "--set",
        action="append",
        metavar="KEY=VALUE",
    )
    ablation: str | None = option(
        None, "vary the split (safeneg-bench list ablations shows the values)", choices=list(ABLATIONS)
    )
    profile: str = option("quick", "budgets, seeds and evaluation episodes", choices=list(PROFILES))
    out: str = option("runs", "the result store", type=nonempty_path)
    device: str | None = option(None, "training device (default: cuda when available)", choices=["cpu", "cuda"])
    episodes: int | None = option(None, "evaluation episodes (default: the profile's)", type=count(1))
    retry_failed: bool = option(False, "rerun jobs that failed before", action="store_true")
    n_neg: int = option(SPLIT.n_neg, "|D_N|", group="split (D_N / D_U)", type=count(1))
    n_union: int = option(SPLIT.n_union, "|D_U|", group="split (D_N / D_U)", type=count(1))
    union_neg_fraction: float = option(
        SPLIT.union_neg_fraction, "non-preferred fraction of D_U", group="split (D_N / D_U)", type=fraction
    )
    data: DataConfig = DataConfig()  # the pool: the command line gives it as DataConfig's options
    progress: bool = False  # training progress on screen (the command line's runs show it)

    def settings(self) -> RunSettings:
        from safeneg_bench.runs.runner import RunSettings

        if self.data.file and len(self.tasks) != 1:
            raise InputError("--pool FILE holds one task's data: give exactly one --task")
        device, out = _device(self.device), Path(self.out)
        return RunSettings(out, self.profile, device, self.data, self.episodes, self.retry_failed, self.progress)

    def seed_list(self) -> list[int]:
        if self.seed and self.seeds:
            raise InputError("give --seeds (a number of seeds) or --seed (one seed, repeatable), not both")
        return list(dict.fromkeys(self.seed)) if self.seed else list(range(self.seeds or PROFILES[self.profile].seeds))

    def plan(self) -> Plan:
        """The jobs, each agent resolved and checked once (an unknown or broken agent fails
        here, before any work), with the references they are normalized by."""
        from safeneg_bench.agents import registry
        from safeneg_bench.runs.runner import Job
        from safeneg_bench.tasks import get_task, list_tasks

        settings = self.settings()
        tasks = [get_task(t).name for t in self.tasks] if self.tasks else [t.name for t in list_tasks()]
        entries = {name: registry.resolve_agent(name) for name in (registry.REFERENCE_AGENT, *self.agents)}
        described = {}
        overrides = {}
        for name, entry in entries.items():  # every job needs its reference, checked without --set
            pairs = self.overrides if name in self.agents else ()
            described[entry.target] = preflight(entry, self.profile, pairs)
            parsed = described[entry.target]["overrides"]
            overrides[name] = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in parsed.items()))
        base = SplitConfig(self.n_neg, self.n_union, self.union_neg_fraction)
        splits = ablation_splits(self.ablation, base) if self.ablation else [base]
        jobs = [
            Job(agent, task, seed, split, overrides[agent], entries[agent])
            for task in tasks
            for split in splits
            for seed in self.seed_list()
            for agent in dict.fromkeys(self.agents)
        ]
        return plan_jobs(jobs, settings, entries, described)


@dataclass(frozen=True)
class RunOptions:
    """How a sweep's jobs run (nothing of their results depends on it)."""

    workers: int = option(
        os.cpu_count() or 1, "parallel jobs, one torch thread each (default: the number of cores)", type=count(1)
    )
    backend: str = option(
        "local", "local processes or Ray core tasks (pip install safeneg-bench[ray])", choices=["local", "ray"]
    )
    address: str | None = option(None, "Ray cluster address (default: start a local Ray)")
    job_timeout: int | None = option(
        None, "seconds a job may run before it is stopped and marked failed (default: no limit)", type=count(1)
    )
    isolate: str | None = option(
        None,
        "run agent code as this unprivileged user (default nobody), unable to read the pool cache (needs root)",
        nargs="?",
        const="nobody",
        metavar="USER",
    )
    dry_run: bool = option(
        False,
        "list the planned jobs and an estimate of their time from the store's results; run nothing",
        action="store_true",
    )

    def isolate_agents(self) -> None:
        """--isolate: every agent process of this command (and of its job processes) runs as the user."""
        from safeneg_bench.agents.isolation import ISOLATE_ENV, agent_user

        if self.isolate is None:
            return
        if self.backend != "local":
            raise InputError("--isolate starts agent processes as another user of this machine: use --backend local")
        os.environ[ISOLATE_ENV] = self.isolate
        agent_user()  # the user exists, is not root, and the harness may switch to it


def _device(name: str | None) -> str:
    """The training device: cuda when available unless named; cuda named where torch sees none
    is refused before any job starts (each job would fail late, one by one)."""
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device on this machine (use --device cpu)")
    return name or ("cuda" if torch.cuda.is_available() else "cpu")


def preflight(entry: AgentEntry, profile: str, pairs: tuple[str, ...] = ()) -> dict:
    """What a job will need of an agent, checked before any work, in a process of its own (the
    harness never imports agent code): its methods, its budget at ``profile`` and its ``--set``
    overrides; returns what the agent says of itself (``AgentProcess.info``)."""
    from safeneg_bench.agents.process import AgentError, describe_agent, static_checks
    from safeneg_bench.profiles import budget_from

    try:
        info = describe_agent(entry.target, pairs)
    except AgentError as err:
        raise InputError(f"agent {entry.name}: {err}") from None
    failed = [f"{name} ({why})" for name, passed, why in static_checks(info) if not passed]
    if failed:
        raise InputError(
            f"agent {entry.name} does not keep the protocol: {'; '.join(failed)} (docs/agent-protocol.md;"
            " safeneg-bench check-agent runs every check)"
        )
    budget_from(info["updates_per_profile"], profile, entry.name)
    return info


@dataclass(frozen=True)
class PlannedJob:
    job: Job  # its agent resolved (job.entry)
    path: Path  # its result file
    pool: str  # its pool's key in result paths
    updates: int | None  # its training budget; None where its agent cannot say (the job fails when it runs)
    stacks_seeds: bool  # its agent trains the seeds of one job as one stacked model (fit_seeds)
    reference: Job | None  # the BC-Pref job it is normalized by; None for a reference
    requested: bool  # asked for, or planned only as another job's reference


@dataclass(frozen=True)
class Plan:
    settings: RunSettings
    jobs: tuple[PlannedJob, ...]  # one per result path, references first

    @property
    def requested(self) -> list[Job]:
        return [planned.job for planned in self.jobs if planned.requested]


def plan_jobs(
    jobs: list[Job], settings: RunSettings, entries: dict | None = None, described: dict | None = None
) -> Plan:
    """The plan of ``jobs`` and their references. Each agent name is resolved once (``entries``
    holds those resolved already) and each agent class described once (``described``: what
    :func:`preflight` found, by target); a class that cannot be described trains one seed per
    job and fails when its job runs, with the reason."""
    from safeneg_bench.agents import registry
    from safeneg_bench.agents.process import AgentError, describe_agent
    from safeneg_bench.errors import BenchError
    from safeneg_bench.profiles import budget_from
    from safeneg_bench.runs.runner import job_path

    entries, described = dict(entries or {}), dict(described or {})

    def resolved(job: Job) -> Job:
        if job.entry is None:
            if job.agent not in entries:
                entries[job.agent] = registry.resolve_agent(job.agent)
            job = dataclasses.replace(job, entry=entries[job.agent])
        return job

    def info(target: str) -> dict | None:
        if target not in described:
            try:
                described[target] = describe_agent(target)
            except (AgentError, BenchError):
                described[target] = None
        return described[target]

    requested = list(dict.fromkeys(resolved(job) for job in jobs))
    asked = set(requested)
    pools = {task: settings.data.key(task) for task in dict.fromkeys(job.task for job in asked)}
    by_path: dict[Path, PlannedJob] = {}
    for job in [resolved(j.reference()) for j in requested] + requested:
        about = info(job.entry.target) or {}
        try:
            updates = budget_from(about["updates_per_profile"], settings.profile, job.entry.name).updates
        except (KeyError, BenchError):
            updates = None
        is_reference = job.agent == registry.REFERENCE_AGENT
        planned = PlannedJob(
            job,
            job_path(job, settings),
            pools[job.task],
            updates,
            bool(about.get("fit_seeds")),
            None if is_reference else resolved(job.reference()),
            job in asked,
        )
        by_path.setdefault(planned.path, planned)
    jobs_in_order = sorted(by_path.values(), key=lambda p: p.job.agent != registry.REFERENCE_AGENT)  # stable
    return Plan(settings, tuple(jobs_in_order))


def _state(planned: PlannedJob) -> str:
    """'done', 'failed', 'unreadable' or 'to run', read without touching the store."""
    from safeneg_bench.runs.results import ResultError, read_result

    if not planned.path.exists():
        return "to run"
    try:
        return "done" if read_result(planned.path).status == "ok" else "failed"
    except ResultError:
        return "unreadable"


def recorded_seconds(out: Path) -> dict[tuple[str, str, str], float]:
    """The median fit + evaluate wall time of the finished results in ``out``, by (agent,
    task, profile)."""
    from safeneg_bench.runs.results import ResultError, find_results, read_result

    times: dict[tuple[str, str, str], list[float]] = {}
    for result_path in find_results(out) if out.exists() else ():
        try:
            result = read_result(result_path)
        except ResultError:
            continue
        if result.status == "ok" and result.wall_time_s:
            times.setdefault((result.agent, result.task, result.profile), []).append(sum(result.wall_time_s.values()))
    return {key: statistics.median(values) for key, values in times.items()}


def describe_plan(plan: Plan, workers: int) -> list[str]:
    """Lines about a plan: each job (agent, task, seed, profile, state, result path), then an
    estimate of the time of those that would run."""
    seconds = recorded_seconds(plan.settings.out)
    profile, lines, known, unknown = plan.settings.profile, [], [], 0
    for planned in plan.jobs:
        job, state = planned.job, _state(planned)
        if state == "failed" and not plan.settings.retry_failed:
            state = "failed (kept; --retry-failed reruns it)"
        role = "" if planned.requested else " (reference)"
        lines.append(f"{state:>10}  {job.entry.name}{role} {job.task} seed {job.seed} {profile}  {planned.path}")
        if state in ("to run", "failed", "unreadable"):
            estimate = seconds.get((job.entry.name, job.task, profile))
            if estimate is None:
                unknown += 1
            else:
                known.append(estimate)
    todo = len(known) + unknown
    if not todo:
        estimate = "nothing to run"
    elif not known:
        estimate = "estimated time unknown (no recorded result of the same agent, task and profile)"
    else:
        total = sum(known)
        estimate = (
            f"estimated compute {total / 60:.1f} min (about {total / 60 / min(workers, todo):.1f} min on {workers}"
            f" worker(s)), the median recorded fit + evaluate time of each job"
            + (
                f"; unknown for {unknown} job(s) with no recorded result of their agent, task and profile"
                if unknown
                else ""
            )
        )
    return [*lines, f"{len(plan.jobs)} planned job(s), {todo} to run: {estimate}"]
