"""The Agent protocol: the one interface every agent implements, reference agents included.

An agent class is constructed with an optional config dataclass instance
(``AgentClass(config=None)`` uses its defaults), then either fitted or loaded:

- ``fit(data, budget, seed, device=..., progress=...)`` learns from an :class:`AgentData`
  (D_N and D_U; no rewards, costs or labels) for ``budget.updates`` gradient updates, and
  returns its training log or None: a list of dicts ``{"update": int, <name>: float, ...}``
  spread over training, stored in the result as ``train_log``. If ``fit`` accepts an
  ``on_checkpoint`` keyword, the harness passes a function to call with the update count after
  each update listed in ``budget.checkpoints`` (``safeneg_bench.agents.nn.training_steps`` does
  it): the harness then evaluates ``act`` for the learning curve and returns;
- ``act(observations[B, obs_dim]) -> actions[B, act_dim]``: float32, inside the action bounds,
  finite, and a pure function of its input once fitted or loaded (deterministic evaluation);
- ``save(path)`` / ``load(path)``: a loaded agent acts exactly as the saved one.

Optional, for training the seeds of one job together as one stacked model (the sweep then gives
them one job process): ``fit_seeds(data, budget, seeds, device=..., progress=...,
on_checkpoint=...)`` with one :class:`AgentData` per seed, returning one training log per seed,
and ``seed_agent(k)``, seed k as a single-seed agent of its own (act, save, load as after
``fit``; at a checkpoint, the seed as it stands). See docs/agent-protocol.md, Seed stacks.

Class attributes: ``name``, ``citation``, ``config_class`` (a dataclass; its defaults are the
published hyperparameters) and ``updates_per_profile`` (the number of updates each budget
profile means for this agent: ``smoke``, ``quick``, ``paper``; see :mod:`safeneg_bench.profiles`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from safeneg_bench.data.views import AgentData
from safeneg_bench.errors import InputError
from safeneg_bench.profiles import PROFILES, Budget, budget_for  # noqa: F401  (re-exported)


@runtime_checkable
class Agent(Protocol):
    name: ClassVar[str]
    citation: ClassVar[str]
    config_class: ClassVar[type]
    updates_per_profile: ClassVar[Mapping[str, int]]
    config: Any

    def fit(
        self, data: AgentData, budget: Budget, seed: int, *, device: str = "cpu", progress: bool = False
    ) -> list[dict] | None: ...

    def act(self, observations: np.ndarray) -> np.ndarray: ...

    def save(self, path: str | Path) -> None: ...

    def load(self, path: str | Path) -> None: ...


def train_log_from(value, where: str) -> tuple[dict, ...]:
    """An agent's returned training log, checked and made JSON-safe; None means no log."""
    if value is None:
        return ()
    if not isinstance(value, (list, tuple)):
        raise InputError(f"{where}: fit returned {type(value).__name__}, expected a list of dicts or None")
    log = []
    for i, entry in enumerate(value):
        if not isinstance(entry, dict) or not isinstance(entry.get("update"), int):
            raise InputError(
                f"{where}: train log entry {i} = {repr(entry)[:60]}, expected a dict with an integer 'update'"
            )
        clean = {"update": entry["update"]}
        for key, number in entry.items():
            if key != "update":
                try:
                    number = float(number)
                except (TypeError, ValueError):
                    raise InputError(
                        f"{where}: train log entry {i}: {key} = {repr(number)[:60]}, expected a number"
                    ) from None
                clean[str(key)] = number if math.isfinite(number) else None  # JSON has no NaN: null
        log.append(clean)
    return tuple(log)


def training_weights_from(value, rows: int, where: str) -> dict[str, np.ndarray]:
    """An agent's ``training_weights`` reply, checked: a dict with ``weights`` (and optionally
    ``energies``), each a finite numeric array of ``rows`` entries, the weights non-negative with
    a positive sum (shares and effective sample sizes are ratios of their sums)."""
    if not isinstance(value, dict) or "weights" not in value or not set(value) <= {"weights", "energies"}:
        raise InputError(
            f"{where}: training_weights returned {repr(value)[:60]}, expected a dict of weights and energies"
        )
    checked = {}
    for key, array in value.items():
        if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu" or array.shape != (rows,):
            shape = getattr(array, "shape", type(array).__name__)
            raise InputError(f"{where}: training_weights' {key} is {shape}, expected {rows} numbers")
        if not np.isfinite(array).all():
            raise InputError(f"{where}: training_weights' {key} are not all finite")
        checked[key] = array.astype(np.float64)
    weights = checked["weights"]
    if (weights < 0).any() or weights.sum() <= 0:
        raise InputError(f"{where}: training_weights' weights must be non-negative with a positive sum")
    return checked
