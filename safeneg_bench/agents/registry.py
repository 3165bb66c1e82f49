"""Finding agents by name.

Four ways to name an agent:
- a built-in name (``nope``, ``bc-union``, ...), listed below as lazy ``module:attr`` strings so
  that listing agents imports no torch;
- a name registered by an installed package in the ``safeneg_bench.agents`` entry-point group;
- ``package.module:Class``;
- ``path/to/file.py:Class``.

An agent given by module or path is filed under its class's ``name`` attribute, which must not
be a name the registry already knows.

``bc-pref`` is the normalizing reference: the harness trains it on D_P. That status is a fact
of this table, not something an agent can claim.
"""

from __future__ import annotations

import difflib
import importlib.metadata
import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path

# The module, not its names: describe_agent is looked up when called (tests replace it).
from safeneg_bench.agents import process
from safeneg_bench.agents.loading import UnknownAgentError, load_class
from safeneg_bench.errors import BenchError

ENTRY_POINT_GROUP = "safeneg_bench.agents"


@dataclass(frozen=True)
class Roles:
    """What each built-in agent is to the benchmark, in one place (every table, figure, gate and
    the demo read it here)."""

    primary: str = "nope"  # the agent the headline is about (NOPE, the paper's method)
    baselines: tuple[str, ...] = ("bc-union", "dwbc", "safedice", "ipl")  # the paper's four
    reference: str = "bc-pref"  # BC on the true preferred set D_P: the normalizer, an oracle
    union: str = "bc-union"  # BC on all of D_U: the goal table's baseline, the headline's floor, the gate's
    flow_ablation: str = "flow-bc"  # NOPE's flow without its weighting
    demo: tuple[str, ...] = ("nope", "bc-union")  # `make demo`'s (with the reference), the longest first


ROLES = Roles()
REFERENCE_AGENT = ROLES.reference
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")

BUILTIN_AGENTS: dict[str, str] = {
    "nope": "safeneg_bench.algorithms.nope:NOPE",
    "nope-eq8": "safeneg_bench.algorithms.nope:NOPEEq8",
    "flow-bc": "safeneg_bench.algorithms.nope:FlowBC",
    "bc-union": "safeneg_bench.algorithms.bc:BC",
    "dwbc": "safeneg_bench.algorithms.dwbc:DWBC",
    "safedice": "safeneg_bench.algorithms.safedice:SafeDICE",
    "ipl": "safeneg_bench.algorithms.ipl:IPL",
    REFERENCE_AGENT: "safeneg_bench.algorithms.bc:BC",
}


@dataclass(frozen=True)
class AgentEntry:
    name: str  # the name results are filed under
    target: str  # "module:attr" or "file.py:attr"
    origin: str  # builtin | entry-point | module | file

    @property
    def is_reference(self) -> bool:
        return self.origin == "builtin" and self.name == REFERENCE_AGENT

    def load(self) -> type:
        return load_class(self.target, self.name, from_file=self.origin == "file")


def _builtins() -> dict[str, AgentEntry]:
    # Only built-ins whose module exists, found without importing it.
    present = {}
    for name, target in BUILTIN_AGENTS.items():
        if importlib.util.find_spec(target.partition(":")[0]) is not None:
            present[name] = AgentEntry(name, target, "builtin")
    return present


def _entry_points() -> dict[str, AgentEntry]:
    return {
        ep.name: AgentEntry(ep.name, ep.value, "entry-point")
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    }


def _class_name(entry: AgentEntry, known: dict[str, AgentEntry]) -> str:
    """The name an agent given by path or module is filed under: its class's ``name``, read in
    a process of its own (the harness never imports agent code)."""
    try:
        name = process.describe_agent(entry.target)["name"]
    except process.AgentError as err:
        raise UnknownAgentError(f"agent {entry.target!r}: {err}") from None
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise UnknownAgentError(
            f"agent {entry.target!r}: class attribute name = {name!r}, expected a name of"
            " letters, digits, '.', '_' or '-'"
        )
    if name in known and not same_class(known[name].target, entry.target):
        raise UnknownAgentError(
            f"agent {entry.target!r}: its name {name!r} is already {known[name].target!r}; give the class another name"
        )
    return name


def same_class(target: str, other: str) -> bool:
    """Whether two targets name one class: the same attribute of the same source file, as each
    one's own process finds it (an agent given by its file's path and the same agent installed as
    a module or entry point are one agent, with one name and one set of results)."""
    if target == other:
        return True
    if target.rpartition(":")[2] != other.rpartition(":")[2]:
        return False
    try:
        sources = {process.describe_agent(t)["source"] for t in (target, other)}
    except (process.AgentError, BenchError):
        return False
    return len(sources) == 1 and "" not in sources


def declaration(target: str, overrides: dict | None = None) -> dict | None:
    """What the class at ``target`` says of itself under these config ``overrides``: ``{"name",
    "updates_per_profile", "schedules"}`` (:attr:`AgentProcess.info`), or None when its code is not
    here to ask. Asked in a process of its own, built-in agents too: the leaderboard, which asks,
    imports no agent code."""
    if ":" not in target:
        return None
    try:
        info = process.describe_agent(target, overrides=process.frozen_overrides(overrides or {}))
    except (process.AgentError, BenchError):
        return None
    return {key: info[key] for key in ("name", "updates_per_profile", "schedules")}


def list_agents() -> list[AgentEntry]:
    known = _entry_points()
    known.update(_builtins())  # a package cannot shadow a built-in name
    return list(known.values())


def resolve_agent(name: str) -> AgentEntry:
    known = {entry.name: entry for entry in list_agents()}
    if name in known:
        return known[name]
    if ":" in name:
        where, _, attr = name.rpartition(":")
        origin = "file" if where.endswith(".py") else "module"
        target = f"{Path(where).resolve()}:{attr}" if origin == "file" else name
        class_name = _class_name(AgentEntry(name, target, origin), known)
        return known.get(class_name) or AgentEntry(class_name, target, origin)  # a known class: its own entry
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.4)
    hint = f"; did you mean {' or '.join(close)}?" if close else ""
    raise UnknownAgentError(
        f"unknown agent {name!r}{hint} (known: {', '.join(sorted(known))}; or give"
        " package.module:Class or path/to/file.py:Class)"
    )
