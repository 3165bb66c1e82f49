"""State values shared by the value-based agents (IPL and NOPE): V(s) on standardized
observations, fitted by expectile regression (IQL: Kostrikov, Nair and Levine, Offline
Reinforcement Learning with Implicit Q-Learning, ICLR 2022, eq. 5)."""

from __future__ import annotations

import torch
from torch import nn

from safeneg_bench.agents.nn import Normalizer, mlp, stack_size


class ValueNetwork(nn.Module):
    """V(s) = mlp(normalize(s)); with ``generators``, one network per seed stacked (inputs [K, N, obs_dim])."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], generators=None):
        super().__init__()
        self.normalizer = Normalizer(obs_dim, stack_size(generators))
        self.net = mlp(obs_dim, 1, hidden, generators=generators)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer(obs)).squeeze(-1)


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """|tau - 1(diff < 0)| * diff^2 per element (IQL eq. 5): tau = 0.5 is half the squared error."""
    return torch.where(diff < 0, 1.0 - expectile, expectile) * diff**2
