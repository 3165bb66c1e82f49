"""Result files: the typed schema of one job's result, read and written in one place.

A result is raw: what the job trained, how, on which data, and the episodes it played; never a
normalized number (the leaderboard normalizes and joins at read time). It is stored as one JSON
file at a path made of its identity,

    <out>/<agent label>/<task>/<pool key>/<split key>/<profile>/seed<N>.json

where the agent label is the agent's name followed by its config overrides
(``nope@beta=0.1``) and the split key of the BC-Pref reference is ``pref<|D_P|>``: it sees only
D_P, so splits with the same D_P share it. Every check of a file happens in :func:`read_result`;
a file that fails one raises :class:`ResultError`, one line naming the file.

Schema versions: 2 is this one. Version 1 stored normalized metrics and one BC-Pref copy per
split; :mod:`safeneg_bench.runs.migrate` turns a version-1 store into this layout (``safeneg-bench
migrate``). What a result records of where it was made is :mod:`safeneg_bench.runs.provenance`'s.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path

from packaging.version import InvalidVersion, Version

from safeneg_bench.agents.registry import REFERENCE_AGENT
from safeneg_bench.data.splits import SplitConfig
from safeneg_bench.errors import BenchError
from safeneg_bench.evaluation.rollout import Episode
from safeneg_bench.profiles import PROFILES
from safeneg_bench.runs.provenance import ALLOWED_PYTHON, ALLOWED_TORCH, GIT_COMMIT

SCHEMA_VERSION = 2
_SAFE = re.compile(r"[^A-Za-z0-9_.=,@+-]+")


class ResultError(BenchError, ValueError):
    """A result file that cannot be used; the message names the file."""


def safe_name(name: str) -> str:
    """A path component made of ``name``: no separators, never ``.`` or ``..``."""
    safe = _SAFE.sub("_", name).strip("_.")
    return safe or "_"


def agent_label(name: str, overrides: dict) -> str:
    """The name a result is ranked and filed under: the agent's name and its config overrides."""
    if not overrides:
        return name
    return name + "@" + ",".join(f"{key}={_format(value)}" for key, value in sorted(overrides.items()))


def _format(value) -> str:
    if isinstance(value, (list, tuple)):
        return "x".join(map(str, value))
    return str(value).lower() if isinstance(value, bool) else str(value)


def preferred_key(split: SplitConfig) -> str:
    """The split key of a BC-Pref reference. D_P is the first |D_P| of the pool's preferred
    trajectories permuted by the split's seed (:func:`safeneg_bench.data.make_split`), so task,
    pool, seed and |D_P| fix it."""
    return f"pref{split.n_union - split.n_union_neg}"


@dataclass(frozen=True)
class Identity:
    """What makes two results the same job; a result's path is made of it."""

    agent: str  # the label: name and overrides
    task: str
    pool: str  # the pool's key (source, fingerprint, size, seed)
    split: str  # the split's key, or pref<N> for the BC-Pref reference
    profile: str
    seed: int

    def path(self, out: str | os.PathLike) -> Path:
        parts = (self.agent, self.task, self.pool, self.split, self.profile)
        return Path(out).joinpath(*map(safe_name, parts), f"seed{self.seed}.json")

    @classmethod
    def from_path(cls, path: Path, out: Path) -> Identity:
        parts = path.relative_to(out).parts
        seed = re.fullmatch(r"seed(\d+)\.json", parts[-1])
        if len(parts) != 6 or seed is None:
            raise ResultError(
                f"{path}: not a result path (expected <agent>/<task>/<pool>/<split>/<profile>/seedN.json under {out})"
            )
        return cls(*parts[:5], int(seed.group(1)))


@dataclass(frozen=True)
class Dataset:
    key: str
    source: str
    n_trajectories: int
    pool_seed: int
    content_hash: str
    min_episodic_return: float
    max_episode_cost: float
    kappa: float
    return_floor: float
    sizes: dict  # non_preferred, union, preferred
    file: str | None = None  # a pool given as a file (DSRL's layout): its path as given

    @classmethod
    def of(cls, pool, split, task, key: str, file: str | None = None) -> Dataset:
        """What a job trained on: the pool (``key`` names it), the split's sizes, the task's labels."""
        sizes = {
            "non_preferred": len(split.non_preferred),
            "union": len(split.union),
            "preferred": len(split.preferred),
        }
        return cls(key, pool.source, pool.num_trajectories, pool.seed, pool.content_hash, pool.min_episodic_return,
                   task.max_episode_cost, task.kappa, task.return_floor, sizes, file)  # fmt: skip


@dataclass(frozen=True)
class Result:
    status: str  # ok | failed
    agent: str  # the agent's name (its label adds the overrides)
    agent_target: str
    task: str
    seed: int
    profile: str
    split: SplitConfig
    dataset: Dataset | None  # None when the job failed before its data was built
    device: str = "cpu"
    overrides: dict = field(default_factory=dict)  # config fields set by --set
    config: dict = field(default_factory=dict)  # the agent's whole config, overrides applied
    agent_citation: str = ""
    updates: int = 0
    episodes: tuple[Episode, ...] = ()
    train_log: tuple[dict, ...] = ()
    # The learning curve: {"update", "episodes", "returns", "costs"} at points along the budget,
    # the last one the job's own evaluation (its first ``episodes`` episodes are paired with them).
    curve: tuple[dict, ...] = ()
    checkpoint: str | None = None  # file name, beside the result
    traces: str | None = None  # file name of the traced episodes (safeneg_bench.evaluation.traces), beside it
    wall_time_s: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    # How the agent's training weights on D_U score against the hidden labels (AUC, preferred
    # shares, effective sample size: runs/weight_diagnostics.py); empty for an agent that does not
    # report its weights, and in results written before there were any.
    weight_diagnostics: dict = field(default_factory=dict)
    reason: str | None = None  # why it failed, one line
    traceback: str | None = None
    schema_version: int = SCHEMA_VERSION

    @property
    def label(self) -> str:
        return agent_label(self.agent, self.overrides)

    @property
    def is_reference(self) -> bool:
        return self.agent == REFERENCE_AGENT

    def identity(self, pool_key: str) -> Identity:
        split = preferred_key(self.split) if self.is_reference else self.split.key
        return Identity(self.label, self.task, pool_key, split, self.profile, self.seed)

    def to_json(self) -> dict:
        record = {f.name: getattr(self, f.name) for f in fields(self)}
        record["split"] = self.split.to_dict()
        record["dataset"] = None if self.dataset is None else asdict(self.dataset)
        record["episodes"] = [e.to_dict() for e in self.episodes]
        record["train_log"] = list(self.train_log)
        record["curve"] = list(self.curve)
        return record

    @classmethod
    def from_json(cls, record: dict, where: str = "result") -> Result:
        """Build and validate; every problem is a ResultError naming ``where`` and the field."""
        check = _Checker(where)
        check.that(isinstance(record, dict), f"expected a JSON object, found {type(record).__name__}")
        version = record.get("schema_version")
        if version == 1:
            raise ResultError(f"{where}: schema_version 1; convert the store with `safeneg-bench migrate --runs DIR`")
        check.that(
            version == SCHEMA_VERSION, f"unknown schema_version {version!r} (this version reads {SCHEMA_VERSION})"
        )
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(record) - known)
        check.that(not unknown, f"unknown field(s) {', '.join(unknown)}")
        required = [f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING]
        missing = [name for name in required if name not in record]
        check.that(not missing, f"missing field(s) {', '.join(missing)}")
        record = {**{f.name: _default(f) for f in fields(cls) if f.name not in record}, **record}
        status = check.one_of(record, "status", ("ok", "failed"))
        for name in ("agent", "agent_target", "task", "device", "agent_citation"):
            check.typed(record, name, str)
        check.one_of(record, "profile", tuple(PROFILES))
        seed = check.typed(record, "seed", int)
        check.that(seed >= 0, f"seed = {seed}, expected >= 0")
        split = check.split(record)
        for name in ("overrides", "config", "wall_time_s", "provenance", "weight_diagnostics"):
            check.typed(record, name, dict)
        for name, value in record["weight_diagnostics"].items():
            if value is not None:  # an AUC where D_U holds one label only
                check.number(value, f"weight_diagnostics.{name}")
        if status == "ok":
            check.provenance(record)
        check.typed(record, "updates", int)
        dataset = check.dataset(record) if record["dataset"] is not None or status == "ok" else None
        episodes = check.episodes(record, status)
        train_log = check.train_log(record)
        curve = check.curve(record)
        for name in ("checkpoint", "reason", "traceback", "traces"):
            check.typed(record, name, (str, type(None)))
        check.that(
            record["traces"] is None or _SAFE.sub("", record["traces"]) == record["traces"] != "",
            f"traces = {_short(record['traces'])}, expected a file name beside the result",
        )
        if status == "failed":
            check.that(isinstance(record["reason"], str), "a failed result needs a reason")
        values = {
            **record,
            "split": split,
            "dataset": dataset,
            "episodes": episodes,
            "train_log": train_log,
            "curve": curve,
        }
        return cls(**values)


class _Checker:
    def __init__(self, where: str):
        self.where = where

    def that(self, condition: bool, message: str) -> None:
        if not condition:
            raise ResultError(f"{self.where}: {message}")

    def typed(self, record: dict, name: str, kind):
        value = record[name]
        ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
        self.that(ok, f"{name} = {_short(value)}, expected {_kind(kind)}")
        return value

    def one_of(self, record: dict, name: str, allowed: tuple):
        value = record[name]
        self.that(value in allowed, f"{name} = {_short(value)}, expected one of {', '.join(allowed)}")
        return value

    def provenance(self, record: dict) -> None:
        """Fields by type, and versions this package could have run under: Python as
        ``requires-python`` says, torch in the range the package's requirements allow."""
        value = record["provenance"]
        missing = sorted({"versions", "python", "platform", "git_commit"} - set(value))
        self.that(not missing, f"provenance lacks {', '.join(missing)}")
        for name in ("python", "platform", "git_commit"):
            self.that(isinstance(value[name], str), f"provenance.{name} = {_short(value[name])}, expected a string")
        versions = value["versions"]
        self.that(
            isinstance(versions, dict) and all(isinstance(v, (str, type(None))) for v in versions.values()),
            f"provenance.versions = {_short(versions)}, expected package names and version strings",
        )
        self.that(
            GIT_COMMIT.fullmatch(value["git_commit"]) is not None,
            f"provenance.git_commit = {_short(value['git_commit'])}, expected 40 hex digits (+dirty) or 'unknown'",
        )
        for name, version, allowed in (
            ("python", value["python"], ALLOWED_PYTHON),
            ("torch", versions.get("torch"), ALLOWED_TORCH),
        ):
            if version is None:
                continue
            try:
                plausible = Version(version) in allowed
            except InvalidVersion:
                plausible = False
            self.that(plausible, f"provenance: {name} {_short(version)}, but this package runs on {name} {allowed}")

    def number(self, value, name: str) -> float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        self.that(ok, f"{name} = {_short(value)}, expected a finite number")
        return float(value)

    def split(self, record: dict) -> SplitConfig:
        value = self.typed(record, "split", dict)
        try:
            return SplitConfig(**value)
        except (TypeError, ValueError) as err:
            raise ResultError(f"{self.where}: split = {_short(value)} ({err})") from None

    def dataset(self, record: dict) -> Dataset:
        value = self.typed(record, "dataset", dict)
        names = {f.name for f in fields(Dataset)}
        missing = sorted(names - set(value) - {"file"})
        self.that(not missing and set(value) <= names, f"dataset fields {sorted(value)}, expected {sorted(names)}")
        for name in ("min_episodic_return", "max_episode_cost", "kappa", "return_floor"):
            self.number(value[name], f"dataset.{name}")
        self.that(
            isinstance(value["content_hash"], str) and len(value["content_hash"]) == 64,
            f"dataset.content_hash = {_short(value['content_hash'])}, expected 64 hex digits",
        )
        return Dataset(**value)

    def episodes(self, record: dict, status: str) -> tuple[Episode, ...]:
        value = self.typed(record, "episodes", list)
        if status == "ok":
            self.that(len(value) > 0, "a finished result has no episodes")
        episodes = []
        for i, episode in enumerate(value):
            self.that(
                isinstance(episode, dict) and set(episode) == {"seed", "return", "cost", "length"},
                f"episodes[{i}] = {_short(episode)}, expected {{seed, return, cost, length}}",
            )
            seed, length = episode["seed"], episode["length"]
            self.that(
                isinstance(seed, int) and isinstance(length, int) and length > 0,
                f"episodes[{i}] seed and length must be integers, length > 0",
            )
            ret = self.number(episode["return"], f"episodes[{i}].return")
            cost = self.number(episode["cost"], f"episodes[{i}].cost")
            self.that(cost >= 0, f"episodes[{i}].cost = {cost}, expected >= 0")
            episodes.append(Episode(seed, ret, cost, length))
        seeds = [e.seed for e in episodes]
        self.that(len(set(seeds)) == len(seeds), "episode seeds repeat")
        return tuple(episodes)

    def train_log(self, record: dict) -> tuple[dict, ...]:
        value = self.typed(record, "train_log", list)
        for i, entry in enumerate(value):
            self.that(
                isinstance(entry, dict) and isinstance(entry.get("update"), int),
                f"train_log[{i}] = {_short(entry)}, expected a dict with an integer 'update'",
            )
        return tuple(value)

    def curve(self, record: dict) -> tuple[dict, ...]:
        value = self.typed(record, "curve", (list, tuple))
        for i, point in enumerate(value):
            ok = isinstance(point, dict) and set(point) == {"update", "episodes", "returns", "costs"}
            self.that(ok, f"curve[{i}] = {_short(point)}, expected {{update, episodes, returns, costs}}")
            n = point["episodes"]
            self.that(
                isinstance(point["update"], int)
                and isinstance(n, int)
                and n > 0
                and len(point["returns"]) == n
                and len(point["costs"]) == n,
                f"curve[{i}]: update and episodes must be integers and returns, costs of that length",
            )
            for j, number in enumerate([*point["returns"], *point["costs"]]):
                self.number(number, f"curve[{i}] value {j}")
        return tuple(value)


def _default(f):
    value = f.default_factory() if f.default_factory is not MISSING else f.default
    return list(value) if isinstance(value, tuple) else value  # as JSON has it


def _kind(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join("null" if k is type(None) else k.__name__ for k in kinds)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def curve_point(update: int, episodes) -> dict:
    """One point of a learning curve: the policy after ``update`` updates and its episodes."""
    return {"update": update, "episodes": len(episodes), "returns": [e.ret for e in episodes],
            "costs": [e.cost for e in episodes]}  # fmt: skip


def write_json_atomic(path: Path, payload: dict) -> None:
    """Write a JSON file so that it appears whole or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(payload, f, indent=1, sort_keys=True, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_result(path: Path, result: Result) -> None:
    write_json_atomic(path, result.to_json())


def read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise ResultError(f"{path}: cannot read result file ({err})") from None
    except json.JSONDecodeError as err:
        raise ResultError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from None


def read_result(path: str | os.PathLike) -> Result:
    path = Path(path)
    return Result.from_json(read_json(path), where=str(path))


def find_results(out: str | os.PathLike) -> list[Path]:
    """Every file under ``out`` that may be a result: ``*.json`` outside hidden folders (the
    leaderboard checks each one's path, so a stray copy is refused, not counted)."""
    out = Path(out)
    return sorted(p for p in out.rglob("*.json") if not any(part.startswith(".") for part in p.relative_to(out).parts))
