"""Small torch helpers that any agent may use: networks, seeding, observation normalization,
checkpoints and a quiet-when-not-a-terminal progress bar. They are part of the public API.

Seed stacks: K seeds of one job can train as one model whose parameters carry a leading seed
axis (``StackedLinear``, ``mlp(..., generators=...)``, ``Normalizer(dim, seeds=K)``), on inputs
[K, B, ...] that hold one batch per seed. A stacked module's state is that of its single-seed
twin with the seed axis in front (shared tensors, such as action bounds, without it), so
:func:`load_seed` copies seed k into the twin, which then acts, saves and loads as usual.
Training computes each seed's losses with :func:`per_seed`, as a stack of one computes them, so
a seed's numbers are the same bit for bit whatever stack it trains in.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import random
from collections.abc import Callable, Iterable, Iterator, Sequence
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


def seed_generators(seeds: Sequence[int], device: str | torch.device = "cpu") -> list[torch.Generator]:
    """One torch generator per seed, seeded with it: a seed's draws never depend on the others."""
    return [torch.Generator(device=device).manual_seed(int(seed)) for seed in seeds]


def stack_size(generators: Sequence[torch.Generator] | None) -> int | None:
    """K for the K generators of a seed stack, None for a single-seed module (no generators):
    the ``seeds`` of a :class:`Normalizer` beside :func:`mlp` layers built with ``generators``."""
    return None if generators is None else len(generators)


_SEED: contextvars.ContextVar[int | None] = contextvars.ContextVar("seed", default=None)
# torch's CPU allocator aligns every tensor to 64 bytes; matrix kernels take other code paths on
# storage that starts elsewhere, and round differently there.
_ALIGNMENT = 64


def _laid_out_alone(part: torch.Tensor) -> torch.Tensor:
    """A seed's part of a stacked tensor where its own allocation would put it: as it is if it
    starts on an allocation boundary, else a copy."""
    return part if part.data_ptr() % _ALIGNMENT == 0 else part.clone()


@contextlib.contextmanager
def only_seed(k: int) -> Iterator[None]:
    """Inside, stacked modules compute seed k alone: they read its part [1, ...] of each stacked
    parameter and buffer (:func:`seed_part`) and take inputs [1, ...]."""
    if _SEED.get() is not None:
        raise RuntimeError(f"only_seed({k}) inside only_seed({_SEED.get()})")
    token = _SEED.set(k)
    try:
        yield
    finally:
        _SEED.reset(token)


def seed_part(tensor: torch.Tensor) -> torch.Tensor:
    """A stacked module's parameter or buffer [K, ...]: all of it, or inside :func:`only_seed`
    the seed's part [1, ...], laid out as a stack of one lays it out."""
    k = _SEED.get()
    return tensor if k is None else _laid_out_alone(tensor[k : k + 1])


def _seed_count(value) -> int | None:
    if isinstance(value, (torch.Tensor, list)):
        return len(value)
    if isinstance(value, dict):
        value = list(value.values())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = [getattr(value, field.name) for field in dataclasses.fields(value)]
    else:
        return None
    return next((n for n in map(_seed_count, value) if n is not None), None)


def _part(value, k: int):
    """Seed k's part of a per-seed argument of :func:`per_seed`."""
    if isinstance(value, torch.Tensor):
        return _laid_out_alone(value[k : k + 1])
    if isinstance(value, list):
        return [value[k]]
    if isinstance(value, dict):
        return {key: _part(item, k) for key, item in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.replace(
            value, **{field.name: _part(getattr(value, field.name), k) for field in dataclasses.fields(value)}
        )
    return value


def _restacked(parts: list):
    first = parts[0]
    if first is None:
        return None
    if isinstance(first, torch.Tensor):
        return torch.cat(parts)
    if isinstance(first, tuple):
        return tuple(_restacked(list(items)) for items in zip(*parts))
    if isinstance(first, dict):
        return {key: _restacked([part[key] for part in parts]) for key in first}
    raise TypeError(f"per_seed: a result of type {type(first).__name__}, expected tensors, tuples, dicts or None")


def per_seed(function: Callable, *args):
    """``function(*args)`` for a stack of K seeds, computed seed by seed as a stack of one computes
    it, then stacked again: the seeds' results along the first axis.

    Seed k's call runs inside :func:`only_seed` on seed k's part of each argument: a tensor's
    [k:k+1] (laid out as its own tensor would be), a list's [item k] (one item per seed, such as
    generators), a dict's or dataclass's fields part by part; other values pass unchanged. K is
    the length of the first tensor or list among the arguments. ``function`` returns tensors
    [1, ...] (or tuples or dicts of them, or None). Over a whole stack, one kernel's rounding
    depends on K (a batched matrix product with one output column; an activation whose
    vectorized and scalar loops round differently, each seed's elements falling in one or the
    other by K): computed alone, a seed's numbers depend on its own inputs only. A result that
    carries a gradient should be a loss that only ``backward`` reads, so that each seed's graph,
    its backward included, stays within its own call."""
    count = next((n for n in map(_seed_count, args) if n is not None), None)
    if count is None:
        raise TypeError("per_seed: no tensor or list among the arguments gives the number of seeds")
    results = []
    for k in range(count):
        with only_seed(k):
            results.append(function(*(_part(arg, k) for arg in args)))
    return _restacked(results)


class StackedLinear(nn.Module):
    """K independent ``nn.Linear(in_features, out_features)``, one per seed: x [K, ..., in] ->
    [K, ..., out], or inside :func:`only_seed` seed k's layer alone, x [1, ..., in]. Seed k's slice
    (weight [k]: [out, in], bias [k]: [1, out]) is initialised exactly as ``nn.Linear`` initialises
    itself, drawn from ``generators[k]``."""

    def __init__(self, in_features: int, out_features: int, generators: Sequence[torch.Generator], bias: bool = True):
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        weights, biases = [], []
        for generator in generators:  # nn.Linear.reset_parameters, with the seed's generator
            weight = torch.empty(out_features, in_features)
            nn.init.kaiming_uniform_(weight, a=math.sqrt(5), generator=generator)
            weights.append(weight)
            if bias:
                bound = 1 / math.sqrt(in_features) if in_features > 0 else 0.0
                biases.append(torch.empty(1, out_features).uniform_(-bound, bound, generator=generator))
        self.weight = nn.Parameter(torch.stack(weights))
        self.bias = nn.Parameter(torch.stack(biases)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rows = x.reshape(x.shape[0], -1, x.shape[-1])  # [K, N, in]: one batched matrix product
        weight = seed_part(self.weight).transpose(1, 2)
        out = torch.bmm(rows, weight) if self.bias is None else torch.baddbmm(seed_part(self.bias), rows, weight)
        return out.reshape(*x.shape[:-1], self.out_features)


def linear(
    in_features: int, out_features: int, bias: bool = True, generators: Sequence[torch.Generator] | None = None
) -> nn.Module:
    """``nn.Linear`` (initialised from torch's global generator), or with ``generators`` a
    :class:`StackedLinear` of one slice per generator."""
    if generators is None:
        return nn.Linear(in_features, out_features, bias=bias)
    return StackedLinear(in_features, out_features, generators, bias=bias)


def weight_product(layer: nn.Module, x: torch.Tensor, columns: slice = slice(None)) -> torch.Tensor:
    """x @ W[:, columns].T without the bias, for an ``nn.Linear`` ([..., in]) or a
    :class:`StackedLinear` ([K, ..., in]): the layer's Jacobian applied to a tangent."""
    if isinstance(layer, StackedLinear):
        rows = x.reshape(x.shape[0], -1, x.shape[-1])
        return torch.bmm(rows, seed_part(layer.weight)[:, :, columns].transpose(1, 2)).reshape(*x.shape[:-1], -1)
    return x @ layer.weight[:, columns].T


def mlp(
    in_dim: int,
    out_dim: int,
    hidden: Iterable[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    output_activation: type[nn.Module] | None = None,
    generators: Sequence[torch.Generator] | None = None,
) -> nn.Sequential:
    """Linear layers of the widths ``hidden`` with ``activation`` between them; with
    ``generators``, one stacked network per generator (inputs [K, B, in_dim])."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [linear(last, width, generators=generators), activation()]
        last = width
    layers.append(linear(last, out_dim, generators=generators))
    if output_activation is not None:
        layers.append(output_activation())
    return nn.Sequential(*layers)


@torch.no_grad()
def load_seed(single: nn.Module, stacked: nn.Module, k: int) -> nn.Module:
    """Copy seed k of ``stacked`` into ``single``, its single-seed twin: each tensor of the
    stacked state is the twin's with a leading seed axis, or the twin's itself where all seeds
    share it. Returns ``single``."""
    own = single.state_dict()
    state = {
        key: value if value.shape == own[key].shape else value[k].reshape(own[key].shape)
        for key, value in stacked.state_dict().items()
    }
    single.load_state_dict(state)
    return single


class Normalizer(nn.Module):
    """Standardizes observations with statistics of the training data (saved with the agent).
    With ``seeds = K`` it holds K sets of statistics, [K, dim], for inputs [K, ..., dim]."""

    def __init__(self, dim: int, seeds: int | None = None):
        super().__init__()
        self.stacked = seeds is not None
        shape = (seeds, dim) if self.stacked else (dim,)
        self.register_buffer("mean", torch.zeros(shape))
        self.register_buffer("std", torch.ones(shape))

    def fit(self, *observations: np.ndarray) -> Normalizer:
        """The statistics of ``observations`` (one array per seed when stacked)."""
        mean = np.stack([o.mean(axis=0) for o in observations])
        std = np.stack([o.std(axis=0) + 1e-3 for o in observations])
        self.mean.copy_(torch.as_tensor(mean).reshape(self.mean.shape))
        self.std.copy_(torch.as_tensor(std).reshape(self.std.shape))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stacked:  # seed k's statistics for seed k's rows
            shape = (x.shape[0], *(1,) * (x.ndim - 2), x.shape[-1])
            return (x - seed_part(self.mean).view(shape)) / seed_part(self.std).view(shape)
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


class SeedSteps:
    """One part (D_U or D_N) of each seed's data with its step arrays concatenated on the device,
    so that a batch of rows per seed is one [K, B] gather. Seed k's rows come from its own rng,
    drawn as ``Trajectories.sample_steps`` draws them alone."""

    def __init__(self, parts: Sequence, device: torch.device, keys: Iterable[str] = ("observations", "actions")):
        self.parts, self.device = list(parts), device
        self.offsets = np.cumsum([0] + [part.num_steps for part in self.parts[:-1]])
        self.tensors = {  # torch.tensor copies: the agent views are read-only
            key: torch.tensor(np.concatenate([getattr(part, key) for part in self.parts]), device=device)
            for key in keys
        }

    def __getitem__(self, key: str) -> torch.Tensor:
        return self.tensors[key]

    def sample(self, rngs: Sequence[np.random.Generator], batch_size: int) -> torch.Tensor:
        """[K, batch_size] rows of the concatenation, seed k's inside its own part."""
        rows = [
            part.sample_steps(rng, batch_size) + offset for part, rng, offset in zip(self.parts, rngs, self.offsets)
        ]
        return torch.as_tensor(np.stack(rows), device=self.device)

    def rows(self, k: int) -> torch.Tensor:
        """Every row of seed k's part, [1, N_k]: for a pass over all of its data."""
        return torch.arange(self.parts[k].num_steps, device=self.device)[None] + int(self.offsets[k])


class SeedStack:
    """For agents that train K seeds of one job as one stacked model.

    The agent defines ``fit_seeds(data, budget, seeds, *, device, progress, on_checkpoint)``:
    ``data`` holds each seed's :class:`AgentData` (a seed's split is its own), and it returns
    one training log per seed; then ``seed_agent(k)`` is seed k as a single-seed agent of its
    own (copies of that seed's modules), whose act, save and load are those of a fitted agent.
    Its losses are computed with :func:`per_seed`, so that a seed trains alike in any stack. The
    agent's single-seed ``fit`` is a stack of one (this class's), so there is one training
    loop; at a checkpoint inside ``fit`` the agent acts as its seed as it stands."""

    def fit(self, data, budget, seed: int, *, device: str = "cpu", progress: bool = False, on_checkpoint=None):
        def checkpoint(update: int) -> None:  # the harness calls self.act meanwhile
            stacked = dict(self.__dict__)
            self.__dict__.update(self.seed_agent(0).__dict__)
            try:
                on_checkpoint(update)
            finally:
                self.__dict__.clear()
                self.__dict__.update(stacked)

        (log,) = self.fit_seeds(
            [data], budget, [seed], device=device, progress=progress, on_checkpoint=on_checkpoint and checkpoint
        )
        self.__dict__.update(self.seed_agent(0).__dict__)
        return log


def normal(shape: Sequence[int], generator, device: torch.device | str = "cpu") -> torch.Tensor:
    """Standard normal draws of ``shape`` from one generator, or, given a list of them (a seed
    stack), [K, *shape[1:]] with seed k's draws from ``generator[k]``, as it would draw them alone."""
    if isinstance(generator, torch.Generator):
        return torch.randn(tuple(shape), generator=generator, device=device)
    return torch.stack([torch.randn(tuple(shape[1:]), generator=g, device=device) for g in generator])


def uniform(shape: Sequence[int], generator, device: torch.device | str = "cpu") -> torch.Tensor:
    """U[0, 1) draws, as :func:`normal` draws normals."""
    if isinstance(generator, torch.Generator):
        return torch.rand(tuple(shape), generator=generator, device=device)
    return torch.stack([torch.rand(tuple(shape[1:]), generator=g, device=device) for g in generator])
