"""Preference learning from non-preferred demonstrations, shared by NOPE and IPL.

Both agents build their preferences the way the NOPE paper does (Section IV-A): every segment
of the unlabeled union D_U is preferred over every segment of the non-preferred set D_N, so the
label is always y = 1 and no annotation is needed. The set of all such pairs is the product
D_U-segments x D_N-segments; drawing one union segment and one non-preferred segment
independently and uniformly is a uniform draw from that product, which is how a batch of pairs
is sampled here.

The Bradley-Terry model (NOPE eq. 1; IPL, Hejna & Sadigh 2023, eq. 1) on the implicit rewards
of the two segments then gives the preference loss (NOPE eq. 5 with y = 1; IPL eq. 5 with the
inverse Bellman operator inside). Steps past a trajectory's end are masked out of every sum
(the valid-step set V_i of NOPE eq. 9).

Batches may hold a leading seed axis (K seeds trained as one stacked model, one batch per seed
from its own data and rng: :func:`sample_seed_pairs`); the losses then come out per seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from safeneg_bench.data.views import AgentData, Segments


@dataclass(frozen=True)
class SegmentBatch:
    """A :class:`Segments` batch as torch tensors, shapes [(K,) B, H, ...] and [(K,) B, H]."""

    observations: torch.Tensor
    actions: torch.Tensor
    next_observations: torch.Tensor
    terminals: torch.Tensor
    mask: torch.Tensor

    @classmethod
    def from_segments(cls, segments: Segments, device: torch.device) -> SegmentBatch:
        # torch.tensor copies: the agent views are read-only numpy arrays.
        return cls(
            *(
                torch.tensor(getattr(segments, key), device=device)
                for key in ("observations", "actions", "next_observations", "terminals", "mask")
            )
        )

    @classmethod
    def stack(cls, batches: Sequence[SegmentBatch]) -> SegmentBatch:
        """K seeds' batches as one, [K, B, H, ...]."""
        return cls(*(torch.stack([getattr(b, f.name) for b in batches]) for f in dataclasses.fields(cls)))

    @property
    def batch_size(self) -> int:
        return self.mask.shape[-2]

    @property
    def horizon(self) -> int:
        return self.mask.shape[-1]

    def flat(self, key: str) -> torch.Tensor:
        """[(K,) B, H, ...] -> [(K,) B*H, ...], so one network pass covers every step of every segment."""
        value, lead = getattr(self, key), self.mask.shape[:-2]
        return value.reshape(*lead, self.batch_size * self.horizon, *value.shape[len(lead) + 2 :])


@dataclass(frozen=True)
class PreferencePairs:
    """B pairs (preferred, non_preferred): preferred from D_U, non_preferred from D_N, y = 1."""

    preferred: SegmentBatch
    non_preferred: SegmentBatch

    def flat(self, key: str) -> torch.Tensor:
        """Both sides stacked, preferred first: [(K,) 2*B*H, ...]."""
        steps_axis = self.preferred.mask.ndim - 2
        return torch.cat([self.preferred.flat(key), self.non_preferred.flat(key)], dim=steps_axis)

    def split(self, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Undo :meth:`flat` for per-step values [..., 2*B*H] -> two [..., B, H]."""
        shape = (self.preferred.batch_size, self.preferred.horizon)
        first, second = values.chunk(2, dim=-1)
        return first.reshape(*values.shape[:-1], *shape), second.reshape(*values.shape[:-1], *shape)


def sample_preference_pairs(
    data: AgentData, rng: np.random.Generator, batch_size: int, horizon: int, device: torch.device
) -> PreferencePairs:
    """A uniform batch of (union segment, non-preferred segment) pairs of horizon H."""
    return PreferencePairs(
        preferred=SegmentBatch.from_segments(data.union.sample_segments(rng, batch_size, horizon), device),
        non_preferred=SegmentBatch.from_segments(data.non_preferred.sample_segments(rng, batch_size, horizon), device),
    )


def sample_seed_pairs(
    data: Sequence[AgentData], rngs: Sequence[np.random.Generator], batch_size: int, horizon: int, device: torch.device
) -> PreferencePairs:
    """:func:`sample_preference_pairs` for each seed from its own data and rng, stacked [K, B, H, ...]."""
    pairs = [sample_preference_pairs(d, rng, batch_size, horizon, device) for d, rng in zip(data, rngs)]
    return PreferencePairs(
        preferred=SegmentBatch.stack([p.preferred for p in pairs]),
        non_preferred=SegmentBatch.stack([p.non_preferred for p in pairs]),
    )


def sample_seed_segments(
    data: Sequence[AgentData], rngs: Sequence[np.random.Generator], batch_size: int, horizon: int, device
) -> SegmentBatch:
    """B union segments of H steps for each seed from its own data and rng, [K, B, H, ...]."""
    return SegmentBatch.stack(
        [
            SegmentBatch.from_segments(d.union.sample_segments(rng, batch_size, horizon), device)
            for d, rng in zip(data, rngs)
        ]
    )


def hold_out(data: AgentData, fraction: float, rng: np.random.Generator) -> tuple[AgentData, AgentData | None]:
    """``data`` split by trajectory into (kept, held out): ``fraction`` of D_U's and of D_N's
    trajectories (rounded, at least one of each and never all) go to the held-out part, drawn by
    ``rng``. Pairs drawn from the held-out part score a critic on segments it never trained on,
    from trajectories it never saw. Held out is None when either set is too small to spare one
    (fewer than two trajectories) or ``fraction`` is 0."""
    parts = []
    for trajectories in (data.union, data.non_preferred):
        n = trajectories.num_trajectories
        held = min(max(int(round(fraction * n)), 1), n - 1) if fraction > 0 else 0
        order = rng.permutation(n)
        parts.append((np.sort(order[held:]), np.sort(order[:held])))
    (union_kept, union_held), (negative_kept, negative_held) = parts
    if len(union_held) == 0 or len(negative_held) == 0:
        return data, None
    kept = dataclasses.replace(
        data, union=data.union.subset(union_kept), non_preferred=data.non_preferred.subset(negative_kept)
    )
    held = dataclasses.replace(
        data, union=data.union.subset(union_held), non_preferred=data.non_preferred.subset(negative_held)
    )
    return kept, held


def masked_segment_sum(values: torch.Tensor, mask: torch.Tensor, discount: float = 1.0) -> torch.Tensor:
    """sum_h discount^h * values[..., h] over the valid steps: [..., B, H] -> [..., B].

    discount = 1 is the segment return of the Bradley-Terry model (eq. 1); discount = gamma is
    NOPE's segment energy (eq. 7)."""
    powers = discount ** torch.arange(values.shape[-1], device=values.device, dtype=values.dtype)
    return (values * mask * powers).sum(-1)


def bradley_terry_loss(
    preferred_rewards: torch.Tensor,
    non_preferred_rewards: torch.Tensor,
    preferred_mask: torch.Tensor,
    non_preferred_mask: torch.Tensor,
    logit_cap: float | None = None,
) -> torch.Tensor:
    """-log P[preferred > non_preferred] under eq. 1, averaged over the pairs: [..., B, H] -> [...]
    (leading axes: seeds, an ensemble). Rewards are per step; with y = 1 the cross-entropy of
    eq. 5 is -log sigmoid(R(tau_1) - R(tau_2)).

    ``logit_cap`` c bounds the model's confidence: the logit x becomes c tanh(x / c), so that
    P lies in [sigmoid(-c), sigmoid(c)] and a pair already ranked with that confidence stops
    pulling the rewards apart."""
    logits = masked_segment_sum(preferred_rewards, preferred_mask) - masked_segment_sum(
        non_preferred_rewards, non_preferred_mask
    )
    if logit_cap is not None:
        logits = logit_cap * torch.tanh(logits / logit_cap)
    return F.softplus(-logits).mean(-1)  # softplus(-x) = -log sigmoid(x), stable for large |x|


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the valid steps only, per seed: mask [K, ...steps] (its first axis the seed),
    values [..., K, ...steps] (the mask broadcasts over leading axes, which are averaged) -> [K]."""
    seed_axis = values.ndim - mask.ndim
    mask = mask.expand_as(values)
    axes = tuple(a for a in range(values.ndim) if a != seed_axis)
    return (values * mask).sum(axes) / mask.sum(axes).clamp_min(1.0)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- tau * source + (1 - tau) * target over the parameters. Buffers (the observation
    normalizer) are fixed once fitted and reach the target when it is created as a copy."""
    for target_param, param in zip(target.parameters(), source.parameters()):
        target_param.lerp_(param, tau)
