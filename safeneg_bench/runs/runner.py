"""Running one job: train one agent on one (task, pool, split, seed), evaluate it, write its result.
The seeds of one job can run together (:func:`run_jobs`): one stacked model when the agent has
``fit_seeds``, one result per seed.

A job's result is raw (:mod:`safeneg_bench.runs.results`): the leaderboard normalizes it by the
BC-Pref reference of the same task, pool, D_P, profile and seed, which is an ordinary job of the
``bc-pref`` agent. A job whose agent raises, or exits, is written as failed with a one-line
reason, and the other jobs go on. A rerun skips finished jobs and, unless ``retry_failed``,
failed ones; a file there that cannot be read is moved aside, never overwritten.
"""

from __future__ import annotations

import dataclasses
import functools
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from safeneg_bench.agents import registry
from safeneg_bench.agents.process import AgentError, AgentProcess
from safeneg_bench.agents.registry import REFERENCE_AGENT, AgentEntry
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import DataConfig
from safeneg_bench.data.views import for_reference
from safeneg_bench.errors import InputError, check_count
from safeneg_bench.evaluation.rollout import evaluate, evaluation_base_seed
from safeneg_bench.evaluation.traces import evaluate_and_trace
from safeneg_bench.profiles import budget_from, get_profile
from safeneg_bench.runs.provenance import provenance
from safeneg_bench.runs.results import Dataset, Identity, Result, ResultError, curve_point, read_result, write_result
from safeneg_bench.runs.weight_diagnostics import weight_diagnostics
from safeneg_bench.tasks import get_task


@dataclass(frozen=True)
class Job:
    agent: str  # as the user named it: a registry name, package.module:Class or path/file.py:Class
    task: str
    seed: int
    split: SplitConfig = field(default_factory=SplitConfig)
    overrides: tuple[tuple[str, object], ...] = ()  # config fields set with --set, sorted by name
    # The agent resolved (registry.resolve_agent), carried from where the job is planned
    # (runs.plan) to its process: resolving an agent given by path starts its code in a process
    # of its own, and every name is resolved once per sweep.
    entry: AgentEntry | None = field(default=None, compare=False, repr=False)

    def reference(self) -> Job:
        return Job(REFERENCE_AGENT, self.task, self.seed, self.split)

    def resolved(self) -> Job:
        """This job with its agent resolved: a no-op for a planned job; a job built by hand (a test,
        ``verify``) is resolved here."""
        return self if self.entry is not None else dataclasses.replace(self, entry=registry.resolve_agent(self.agent))


@dataclass(frozen=True)
class RunSettings:
    out: Path
    profile: str = "quick"
    device: str = "cpu"
    data: DataConfig = field(default_factory=DataConfig)
    episodes: int | None = None  # None: the profile's number
    retry_failed: bool = False
    progress: bool = False

    def __post_init__(self) -> None:
        if self.episodes is not None:
            check_count("evaluation episodes", self.episodes)

    @property
    def num_episodes(self) -> int:
        return get_profile(self.profile).episodes if self.episodes is None else self.episodes


def blank_result(job: Job, settings: RunSettings, **values) -> Result:
    """A job's result before anything is trained: who, on which task, split, profile and seed."""
    entry = job.resolved().entry
    who = {"agent": entry.name, "agent_target": entry.target, "overrides": dict(job.overrides)}
    values = {"status": "ok", "dataset": None, **who, **values}
    return Result(task=job.task, seed=job.seed, profile=settings.profile, split=job.split, **values)


def job_identity(job: Job, settings: RunSettings) -> Identity:
    return blank_result(job, settings).identity(settings.data.key(job.task))


def job_path(job: Job, settings: RunSettings) -> Path:
    return job_identity(job, settings).path(settings.out)


def check_data(jobs: list[Job], settings: RunSettings) -> None:
    """Build any missing pool and try every split before training anything, so that a request
    the data cannot meet fails at once, with the pool's counts, instead of job by job."""
    for task in sorted({j.task for j in jobs}):
        pool = settings.data.pool(task, settings.progress)
        for split, seed in sorted({(j.split, j.seed) for j in jobs if j.task == task}, key=str):
            make_split(pool, split, seed)


def job_state(job: Job, settings: RunSettings, log=print) -> str | None:
    """'ok', 'failed', or None when there is no result; an unreadable file is moved aside."""
    path = job_path(job, settings)
    if not path.exists():
        return None
    try:
        return read_result(path).status
    except ResultError as err:
        # its checkpoint and traces (seed<N>.pt, seed<N>.traces.npz, ...) go with it: the rerun
        # writes files of the same names
        stamp = time.strftime("%Y%m%dT%H%M%S")
        siblings = [p for p in path.parent.glob(f"{path.stem}.*") if ".unreadable-" not in p.name]
        for sibling in siblings:
            sibling.rename(sibling.with_name(f"{sibling.name}.unreadable-{stamp}"))
        aside = path.with_name(f"{path.name}.unreadable-{stamp}")
        log(f"moved aside {aside} ({err}) with {len(siblings) - 1} file(s) beside it; the job runs again")
        return None


def needs_run(job: Job, settings: RunSettings) -> bool:
    state = job_state(job, settings)
    return state is None or (state == "failed" and settings.retry_failed)


def describe(job: Job, result: Result, settings: RunSettings) -> str:
    """One line about a finished or failed job."""
    where = job_path(job, settings)
    if result.status == "ok":
        returns, costs = [e.ret for e in result.episodes], [e.cost for e in result.episodes]
        return (
            f"ok     {result.label:>10} {job.task} seed {job.seed}: return {sum(returns) / len(returns):.1f},"
            f" cost {sum(costs) / len(costs):.1f} over {len(costs)} episodes  -> {where}"
        )
    return f"FAILED {result.label:>10} {job.task} seed {job.seed}: {result.reason}  -> {where}"


def _one_line(err: BaseException) -> str:
    if isinstance(err, AgentError):
        return str(err)  # already one line, naming what the agent raised
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".strip()


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"


def training_progress(label: str, task: str, seeds: list[int], update: int, updates: int, seconds: float) -> str:
    """One line of a job's progress: how far its training is and, at the rate so far, how long it
    has left (the curve's evaluations included, the final one not)."""
    left = seconds / update * (updates - update)
    return (
        f"  ... {label} {task} seed {','.join(map(str, seeds))}: {update:,} of {updates:,} updates"
        f" ({update / updates:.0%}) in {_duration(seconds)}, about {_duration(left)} left to train"
    )


def run_job(job: Job, settings: RunSettings) -> Result:
    """Train and evaluate one job and write its result (status ok or failed)."""
    return run_jobs([job], settings)[0]


def run_jobs(jobs: list[Job], settings: RunSettings) -> list[Result]:
    """Train and evaluate jobs that differ in their seed only, as one stacked model when the
    agent trains seed stacks (``fit_seeds``), and write each seed's result where its own job
    would. If the agent fails, every seed fails with the reason."""
    results = [blank_result(job, settings, device=settings.device, provenance=provenance()) for job in jobs]
    try:
        results = _train_and_evaluate(jobs, results, settings)
    except (Exception, SystemExit) as err:  # one agent's failure, or exit, must not stop the sweep
        failure = dict(status="failed", reason=_one_line(err), traceback=traceback.format_exc(limit=8))
        results = [dataclasses.replace(result, **failure) for result in results]
    for job, result in zip(jobs, results):
        write_result(job_path(job, settings), result)
    return results


def _train_and_evaluate(jobs: list[Job], results: list[Result], settings: RunSettings) -> list[Result]:
    first, seeds = jobs[0], [job.seed for job in jobs]
    if any(dataclasses.replace(job, seed=first.seed) != first for job in jobs):
        raise InputError("jobs trained together must differ in their seed only")
    task = get_task(first.task)
    pool = settings.data.pool(task.name, settings.progress)
    splits = [make_split(pool, job.split, job.seed) for job in jobs]  # each seed draws its own split
    view = for_reference if first.agent == REFERENCE_AGENT else for_agent
    with AgentProcess(first.resolved().entry.target, results[0].overrides) as agent:
        info = agent.info
        budget = budget_from(info["updates_per_profile"], settings.profile, results[0].label)
        n = get_profile(settings.profile).curve_episodes
        base_seeds = [evaluation_base_seed(seed) for seed in seeds]
        acts = [functools.partial(agent.act, seed_index=k) for k in range(len(jobs))]
        curves: list[list[dict]] = [[] for _ in jobs]

        def checkpoint_point(update: int) -> None:  # the learning curves' intermediate points
            for curve, act, base_seed in zip(curves, acts, base_seeds):
                curve.append(curve_point(update, evaluate(act, task, n, base_seed=base_seed)))
            if settings.progress:
                seconds = time.perf_counter() - started
                print(
                    training_progress(results[0].label, task.name, seeds, update, budget.updates, seconds), flush=True
                )

        data = [view(pool, split) for split in splits]
        options = dict(device=settings.device, progress=settings.progress, on_checkpoint=checkpoint_point)
        started = time.perf_counter()
        logs = agent.train(data, budget, seeds, **options)
        fit_seconds = (time.perf_counter() - started) / len(jobs)  # each seed's share of the stack's time
        done = []
        for k, (job, result) in enumerate(zip(jobs, results)):
            checkpoint = job_path(job, settings).with_suffix(".pt")
            checkpoint.parent.mkdir(parents=True, exist_ok=True)
            agent.save(checkpoint, seed_index=k)
            # hidden from the agent: its D_U's labels and step costs score its weights ({} unless it weights)
            labels, costs = pool.preferred[splits[k].union], pool.costs[pool.step_indices(splits[k].union)]
            weights = weight_diagnostics(agent, data[k].union, labels, k, step_costs=costs)
            # the first evaluation episodes are then traced for pictures (not timed; evaluation.traces)
            episodes, traces, seconds = evaluate_and_trace(
                acts[k], task, settings.num_episodes, base_seeds[k], checkpoint, progress=settings.progress
            )
            curves[k].append(curve_point(budget.updates, episodes))
            dataset = Dataset.of(pool, splits[k], task, settings.data.key(task.name), settings.data.file)
            stack = {"trained_with_seeds": seeds} if info["fit_seeds"] else {}  # one stacked model held these seeds
            done.append(dataclasses.replace(
                result, agent_citation=str(info["citation"]), updates=budget.updates, config=info["config"],
                dataset=dataset, episodes=tuple(episodes), train_log=tuple(logs[k]), curve=tuple(curves[k]),
                checkpoint=checkpoint.name, traces=traces, wall_time_s={"fit": fit_seconds, "evaluate": seconds},
                provenance={**result.provenance, **stack}, weight_diagnostics=weights))  # fmt: skip
    return done
