"""Running jobs: one job trains one agent on one (task, seed, split) and evaluates it.

Every job is normalized by its BC-Pref reference (same task, seed and split): a job is trained
and evaluated (:func:`train_job`), then normalized and written (:func:`finish_job`), which trains
the reference on D_P if it is not on disk yet. A sweep trains one reference per D_P and
shares it between splits that have the same D_P (:func:`reference_owners`). A rerun skips
finished jobs and, unless ``retry_failed``, failed ones. A job whose agent raises is marked failed with a one-line reason;
the other jobs go on.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safeneg_bench.agents import budget_for
from safeneg_bench.agents.registry import REFERENCE_AGENT, AgentEntry, resolve_agent
from safeneg_bench.data import SplitConfig, TrajectoryPool, for_agent, make_split
from safeneg_bench.data.sources import data_dir, default_pool, ensure_pool, pool_path
from safeneg_bench.data.views import for_reference
from safeneg_bench.evaluation.metrics import episode_scores, statistic
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.runs.store import SCHEMA_VERSION, provenance, read_result, result_path, write_json_atomic
from safeneg_bench.tasks import get_task

# Evaluation episodes and default number of seeds per profile; paper = the NOPE paper's 50
# episodes and 5 seeds.
EPISODES = {"smoke": 4, "quick": 50, "paper": 50}
PROFILE_SEEDS = {"smoke": 1, "quick": 3, "paper": 5}


@dataclass(frozen=True)
class DataConfig:
    source: str | None = None  # None: the task's default source
    n_trajectories: int | None = None  # None: the task's default pool size
    pool_seed: int = 0

    def resolve(self, task: str) -> tuple[str, int]:
        source, size = default_pool(task)
        return self.source or source, self.n_trajectories or size

    def key(self, task: str) -> str:
        """The name of the task's pool file (source, its fingerprint, size, seed): results on
        different pools never mix."""
        source, size = self.resolve(task)
        return pool_path(task, source, size, self.pool_seed).stem


@dataclass(frozen=True)
class Job:
    agent: str  # as the user named it: a registry name, package.module:Class or path/file.py:Class
    task: str
    seed: int
    split: SplitConfig = field(default_factory=SplitConfig)


@dataclass(frozen=True)
class RunSettings:
    out: Path
    profile: str = "quick"
    device: str = "cpu"
    data: DataConfig = field(default_factory=DataConfig)
    episodes: int | None = None  # None: the profile's number
    retry_failed: bool = False
    progress: bool = False

    @property
    def num_episodes(self) -> int:
        return self.episodes or EPISODES[self.profile]


def cached_pool_hash(record: dict) -> str | None:
    """Content hash of the cached pool file a result names, or None when it is not on disk."""
    import h5py

    path = data_dir() / record["task"] / f"{record['dataset']['key']}.hdf5"
    if not path.exists():
        return None
    try:
        with h5py.File(path, "r") as f:
            return str(f["safeneg"].attrs["content_hash"])
    except (OSError, KeyError):
        return None


def job_path(job: Job, settings: RunSettings) -> Path:
    return result_path(settings.out, resolve_agent(job.agent).name, job.task, settings.data.key(job.task), job.split.key, job.seed)


def check_data(jobs: list[Job], settings: RunSettings) -> dict[str, TrajectoryPool]:
    """Build any missing pool and try every split before training anything, so that a request
    the data cannot meet fails at once, with the pool's counts, instead of job by job. Returns
    the pools by task."""
    pools = {}
    for task in sorted({j.task for j in jobs}):
        source, size = settings.data.resolve(task)
        pools[task] = pool = ensure_pool(task, source, size, settings.data.pool_seed, progress=settings.progress)
        for split, seed in sorted({(j.split, j.seed) for j in jobs if j.task == task}, key=str):
            make_split(pool, split, seed)
    return pools


def job_state(job: Job, settings: RunSettings) -> str | None:
    """'ok', 'failed', or None when there is no readable result."""
    path = job_path(job, settings)
    if not path.exists():
        return None
    try:
        return read_result(path)["status"]
    except ValueError:
        return None  # unreadable: the job is redone and the file replaced


def needs_run(job: Job, settings: RunSettings) -> bool:
    state = job_state(job, settings)
    return state is None or (state == "failed" and settings.retry_failed)


def describe(job: Job, record: dict, settings: RunSettings) -> str:
    """One line about a finished or failed job."""
    where = job_path(job, settings)
    if record["status"] == "ok":
        m = record["metrics"]
        return (f"ok     {record['agent']:>10} {job.task} seed {job.seed}: return {m['mean_return']:.1f},"
                f" cost {m['mean_cost']:.1f}, normalized return {m['normalized_return']:.2f},"
                f" normalized cost {m['normalized_cost']:.3f}  -> {where}")
    return f"FAILED {record['agent']:>10} {job.task} seed {job.seed}: {record['reason']}  -> {where}"


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".strip()


def run_job(job: Job, settings: RunSettings) -> dict:
    """Train and evaluate one job and write its result (status ok or failed)."""
    return finish_job(job, train_job(job, settings), settings)


def train_job(job: Job, settings: RunSettings) -> dict:
    """Train and evaluate one job and save its checkpoint; returns the record, not yet written
    and not yet normalized (:func:`finish_job` does both), so that a sweep can train a job while
    its reference still trains."""
    entry = resolve_agent(job.agent)
    base = {"schema_version": SCHEMA_VERSION, "agent": entry.name, "agent_target": entry.target, "task": job.task,
            "seed": job.seed, "split": job.split.to_dict(), "profile": settings.profile, "device": settings.device,
            "provenance": provenance()}
    try:
        return {**base, **_train_and_evaluate(job, entry, settings), "status": "ok"}
    except Exception as err:  # noqa: BLE001 - one agent's failure must not stop the sweep
        return _failed(base, err)


def finish_job(job: Job, record: dict, settings: RunSettings) -> dict:
    """Normalize a trained record by the job's BC-Pref reference (trained now if missing; a
    BC-Pref job is its own) and write it."""
    if record["status"] == "ok":
        try:
            reference = None if resolve_agent(job.agent).is_reference else reference_record(job, settings)
            record = _normalized(record, reference, job, settings)
        except Exception as err:  # noqa: BLE001
            record = _failed(record, err)
    write_json_atomic(job_path(job, settings), record)
    return record


def _failed(record: dict, err: BaseException) -> dict:
    return {**record, "status": "failed", "reason": _one_line(err), "traceback": traceback.format_exc(limit=8)}


def reference_owners(references: list[Job], pools: dict[str, TrajectoryPool],
                     settings: RunSettings) -> dict[Job, Job]:
    """BC-Pref job -> the BC-Pref job whose result it shares (itself when it trains its own).

    BC-Pref sees only D_P and its seed, so two splits with the same D_P give the same BC-Pref;
    splits that differ only in |D_N| do (``make_split`` permutes the preferred trajectories on
    their own), so the neg_size ablation trains one reference per (task, seed), not five. A job
    with a finished result is preferred as the owner, then the first in order."""
    keys = {job: (job.task, job.seed, make_split(pools[job.task], job.split, job.seed).preferred.tobytes())
            for job in references}
    owners: dict[tuple, Job] = {}
    for job in sorted(references, key=lambda j: job_state(j, settings) != "ok"):  # stable: finished first
        owners.setdefault(keys[job], job)
    return {job: owners[keys[job]] for job in references}


def share_reference(owner: Job, job: Job, settings: RunSettings) -> dict:
    """Write ``job``'s BC-Pref result as ``owner``'s (same task, seed and D_P: the same model and
    episodes), with ``job``'s split and a ``shared_from`` field naming the owner's file."""
    path, owner_path = job_path(job, settings), job_path(owner, settings)
    record = read_result(owner_path)
    shared_from = str(owner_path.relative_to(settings.out))
    if record["status"] != "ok":
        record = {**record, "reason": f"shares the BC-Pref of {shared_from}, which failed: {record['reason']}"}
    else:
        sizes = {**record["dataset"]["sizes"], "non_preferred": job.split.n_neg}
        record = {**record, "dataset": {**record["dataset"], "sizes": sizes},
                  "reference": {**record["reference"], "result": path.name},
                  "checkpoint": str(Path("..") / owner_path.parent.name / record["checkpoint"])}
    record = {**record, "split": job.split.to_dict(), "shared_from": shared_from}
    write_json_atomic(path, record)
    return record


def reference_record(job: Job, settings: RunSettings) -> dict:
    """The BC-Pref result of the job's (task, seed, split), trained now if missing."""
    reference_job = dataclasses.replace(job, agent=REFERENCE_AGENT)
    state = job_state(reference_job, settings)
    record = run_job(reference_job, settings) if state is None else read_result(job_path(reference_job, settings))
    if record["status"] != "ok":
        raise RuntimeError(f"BC-Pref reference failed: {record['reason']}")
    return record


def _train_and_evaluate(job: Job, entry: AgentEntry, settings: RunSettings) -> dict:
    task = get_task(job.task)
    source, size = settings.data.resolve(task.name)
    pool = ensure_pool(task.name, source, size, settings.data.pool_seed, progress=settings.progress)
    split = make_split(pool, job.split, job.seed)
    agent_class = entry.load()
    budget = budget_for(agent_class, settings.profile)
    agent = agent_class()
    data = for_reference(pool, split) if entry.is_reference else for_agent(pool, split)

    started = time.perf_counter()
    agent.fit(data, budget, job.seed, device=settings.device, progress=settings.progress)
    fit_seconds = time.perf_counter() - started
    checkpoint = job_path(job, settings).with_suffix(".pt")
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    agent.save(checkpoint)
    started = time.perf_counter()
    # The same evaluation seeds for every agent of a (task, seed): episodes are paired.
    episodes = evaluate(agent.act, task, episodes=settings.num_episodes, base_seed=10_000 * (job.seed + 1),
                        progress=settings.progress)
    evaluate_seconds = time.perf_counter() - started

    return {
        "agent_citation": getattr(agent_class, "citation", ""),
        "updates": budget.updates,
        "config": _plain(dataclasses.asdict(agent.config)) if dataclasses.is_dataclass(agent.config) else {},
        "dataset": {"key": settings.data.key(task.name), "source": pool.source, "n_trajectories": pool.num_trajectories, "pool_seed": pool.seed,
                    "content_hash": pool.content_hash, "min_episodic_return": pool.min_episodic_return,
                    "max_episode_cost": task.max_episode_cost, "kappa": task.kappa,
                    "return_floor": task.return_floor,
                    "sizes": {"non_preferred": len(split.non_preferred), "union": len(split.union),
                              "preferred": len(split.preferred)}},
        "episodes": [e.to_dict() for e in episodes],
        "checkpoint": checkpoint.name,
        "wall_time_s": {"fit": fit_seconds, "evaluate": evaluate_seconds},
    }


def _normalized(record: dict, reference: dict | None, job: Job, settings: RunSettings) -> dict:
    """The record with its reference and metrics; ``reference`` is the BC-Pref result, None for
    BC-Pref itself (its own reference)."""
    returns = np.array([e["return"] for e in record["episodes"]])
    costs = np.array([e["cost"] for e in record["episodes"]])
    if reference is None:
        summary = {"agent": REFERENCE_AGENT, "result": job_path(job, settings).name,
                   "mean_return": float(returns.mean()), "mean_cost": float(costs.mean())}
    else:
        ref_path = job_path(dataclasses.replace(job, agent=REFERENCE_AGENT), settings)
        summary = {"agent": REFERENCE_AGENT, "result": str(ref_path.relative_to(settings.out)),
                   "mean_return": reference["metrics"]["mean_return"], "mean_cost": reference["metrics"]["mean_cost"]}
    dataset = record["dataset"]
    metrics = episode_metrics(returns, costs, dataset["min_episodic_return"], summary["mean_return"],
                              summary["mean_cost"], dataset["max_episode_cost"], dataset["kappa"])
    return {**record, "reference": summary, "metrics": metrics}


def episode_metrics(returns: np.ndarray, costs: np.ndarray, min_return: float, reference_return: float,
                    reference_cost: float, max_cost: float, kappa: float) -> dict:
    """Single-run point metrics; the leaderboard recomputes them (with CIs) from the episodes."""
    scores = episode_scores(returns, costs, min_return, reference_return, reference_cost, max_cost, kappa)
    metrics = {name: statistic(name)(values) for name, values in scores.items()}
    metrics["mean_return"] = metrics.pop("return")
    metrics["mean_cost"] = metrics.pop("cost")
    return metrics


def _plain(value):
    """JSON-safe copy of a config (tuples become lists, numpy scalars become numbers)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
