"""The training loop of the built-in agents, written once; any agent may use it.

An agent subclasses :class:`Trainer` and writes its set-up and its update:

    class MyAgent(Trainer):
        training_state = ("_optimizer", "_steps")  # what prepare adds that acting does not need

        def prepare(self, data: list[AgentData], updates: int) -> None:
            ...  # stacked networks (one per seed), optimizers, samplers

        def update(self, step: int) -> dict[str, torch.Tensor]:
            ...  # one update of every seed of the stack; step counts 1..updates
            return {"loss": losses.detach()}  # [K]: seed k's value at [k]

Then ``fit_seeds(data, budget, seeds)`` trains, and ``fit`` is a stack of one
(:class:`~safeneg_bench.agents.nn.SeedStack`):

1. seeding: ``self.seeds`` (the stack's seeds), ``self.device`` and ``self.rngs``, seed k's numpy
   generator ``np.random.default_rng(seeds[k])`` for its batches; then ``prepare``, which draws
   the networks' initial parameters from generators of its own (``seed_generators``);
2. ``update(step)`` for every step of the budget, with a progress bar, and after each step
   listed in ``budget.checkpoints`` the harness's ``on_checkpoint`` (it evaluates the policy
   for the learning curve: :func:`~safeneg_bench.agents.nn.training_steps`);
3. at the log points (``log_points``: by default :func:`~safeneg_bench.agents.nn.log_steps`, 20
   spread over training, the last included) one entry per seed of what ``update`` returned,
   ``{"update": step, name: float(values[name][k]), ...}`` (``log_entries``);
4. ``finish``: the attributes named in ``training_state`` (and ``rngs``) are dropped and every
   module is put in eval mode.

``start(data, seeds, updates)`` is step 1 alone, for tests and benchmarks that step the updates
themselves. ``log_points``, ``log_entries`` and ``finish`` may be overridden (NOPE logs
diagnostics that it computes at its log points only). The agent still writes ``seed_agent``,
``act``, ``save`` and ``load`` (docs/agent-protocol.md).
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from safeneg_bench.agents.nn import SeedStack, log_steps, training_steps
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.data.views import AgentData


class Trainer(SeedStack, abc.ABC):
    """``fit_seeds`` from an agent's ``prepare`` and ``update`` (module docstring). Both are
    abstract: a class that lacks one cannot be constructed, and says which it lacks."""

    name: ClassVar[str]
    # Attributes that prepare or update set and acting, saving and seed_agent do not read.
    training_state: ClassVar[tuple[str, ...]] = ()

    @abc.abstractmethod
    def prepare(self, data: list[AgentData], updates: int) -> None:
        """Networks, optimizers and samplers for ``updates`` updates on ``data`` (one
        :class:`AgentData` per seed of ``self.seeds``)."""

    @abc.abstractmethod
    def update(self, step: int) -> dict[str, torch.Tensor]:
        """Update ``step`` (1-based) of every seed; returns the per-seed values [K] to log."""

    def start(self, data: list[AgentData], seeds: Sequence[int], updates: int, device: str = "cpu") -> None:
        """Seeding and ``prepare``: what ``fit_seeds`` does before its first update."""
        self.seeds = list(seeds)
        self.device = torch.device(device)
        self.rngs = [np.random.default_rng(seed) for seed in self.seeds]
        self.prepare(data, updates)

    def fit_seeds(
        self,
        data: list[AgentData],
        budget: Budget,
        seeds: list[int],
        *,
        device: str = "cpu",
        progress: bool = False,
        on_checkpoint=None,
    ) -> list[list[dict]]:
        """Each seed's networks, trained together on its own data; one training log per seed."""
        self.start(data, seeds, budget.updates, device)
        logs: list[list[dict]] = [[] for _ in self.seeds]
        points = self.log_points(budget.updates)
        for step in training_steps(budget, f"{self.name} fit", progress, on_checkpoint):
            values = self.update(step)
            if step in points:
                for log, entry in zip(logs, self.log_entries(step, values)):
                    log.append(entry)
        self.finish()
        return logs

    def log_points(self, updates: int) -> set[int]:
        """The steps after which the training logs get an entry."""
        return log_steps(updates)

    def log_entries(self, step: int, values: dict[str, torch.Tensor]) -> list[dict]:
        """Each seed's log entry after ``step`` from what ``update`` returned."""
        return [
            {"update": step, **{key: float(value[k]) for key, value in values.items()}} for k in range(len(self.seeds))
        ]

    def finish(self) -> None:
        """After training (and on a loaded or seed agent): training state dropped, modules in eval mode."""
        for key in ("rngs", *self.training_state):
            self.__dict__.pop(key, None)
        for value in vars(self).values():
            if isinstance(value, nn.Module):
                value.eval()
