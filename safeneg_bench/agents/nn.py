"""Small torch helpers that any agent may use: networks, seeding, observation normalization,
checkpoints and a quiet-when-not-a-terminal progress bar. They are part of the public API."""

from __future__ import annotations

import dataclasses
import random
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from safeneg_bench.progress import progress_bar  # re-exported: part of the agents' public API


def seed_everything(seed: int) -> torch.Generator:
    """Seed python, numpy and torch; return a torch generator for the agent's own sampling."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def mlp(
    in_dim: int,
    out_dim: int,
    hidden: Iterable[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    output_activation: type[nn.Module] | None = None,
) -> nn.Sequential:
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    if output_activation is not None:
        layers.append(output_activation())
    return nn.Sequential(*layers)


class Normalizer(nn.Module):
    """Standardizes observations with statistics of the training data (saved with the agent)."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, observations: np.ndarray) -> Normalizer:
        self.mean.copy_(torch.as_tensor(observations.mean(axis=0)))
        self.std.copy_(torch.as_tensor(observations.std(axis=0) + 1e-3))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class ActionBounds(nn.Module):
    """Maps actions between the task's bounds and [-1, 1], where the networks work (saved with
    the agent as two buffers)."""

    def __init__(self, low: np.ndarray, high: np.ndarray):
        super().__init__()
        low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.register_buffer("center", torch.as_tensor((high + low) / 2))
        self.register_buffer("scale", torch.as_tensor((high - low) / 2))

    def to_unit(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions - self.center) / self.scale

    def from_unit(self, unit: torch.Tensor) -> torch.Tensor:
        return self.center + self.scale * unit


def config_from(config_class: type, stored: dict):
    """A config rebuilt from a checkpoint's stored dict (JSON-like lists become tuples again)."""
    return config_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()})


def save_checkpoint(path: str | Path, config, modules: dict[str, nn.Module], **extra) -> None:
    torch.save(
        {
            "config": dataclasses.asdict(config),
            "modules": {k: m.state_dict() for k, m in modules.items()},
            "extra": extra,
        },
        Path(path),
    )


def load_checkpoint(path: str | Path) -> dict:
    """weights_only=True: a checkpoint holds tensors and plain values, never code."""
    return torch.load(Path(path), map_location="cpu", weights_only=True)


def training_steps(budget, description: str, progress: bool, on_checkpoint=None):
    """The update numbers 1..budget.updates, with a progress bar; after each update listed in
    ``budget.checkpoints`` it calls ``on_checkpoint(update)`` (where the harness evaluates the
    policy for the learning curve), so a training loop is ``for step in training_steps(...)``."""
    marks = set(getattr(budget, "checkpoints", ())) if on_checkpoint is not None else set()
    with progress_bar(budget.updates, description, progress) as bar:
        for step in range(1, budget.updates + 1):
            yield step
            bar.update()
            if step in marks:
                on_checkpoint(step)


def log_steps(updates: int, points: int = 20) -> set[int]:
    """``points`` update numbers spread evenly over 1..updates, the last among them: where a
    training log records its entries."""
    return {max(1, round(updates * (i + 1) / points)) for i in range(points)}
