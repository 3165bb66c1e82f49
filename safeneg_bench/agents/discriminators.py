"""Regularizers for critics and discriminators that any agent may use."""

from __future__ import annotations

from collections.abc import Callable

import torch

# Added to every gradient component before its norm, as SafeDICE's authors do (float32 machine
# epsilon): the norm's own gradient stays finite where the input gradient is exactly zero.
_NORM_EPS = float(torch.finfo(torch.float32).eps)


def interpolate(a: torch.Tensor, b: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """u * a + (1 - u) * b, with u of shape [(K,) B, 1] broadcast over features."""
    return u * a + (1 - u) * b


def gradient_penalty(
    fn: Callable[[torch.Tensor], torch.Tensor], inputs: torch.Tensor, target_norm: float
) -> torch.Tensor:
    """E[(||d fn(x) / dx|| - target_norm)^2] over the rows of ``inputs`` (the second to last
    axis: one penalty per seed of a stack, whose seeds' outputs depend on their own rows only).

    target_norm = 1 is the two-sided penalty of WGAN-GP (Gulrajani et al., 2017, eq. 3), which
    SafeDICE puts on its discriminator; target_norm = 0 penalizes the squared gradient norm,
    SafeDICE's smoothness term on nu. ``create_graph`` keeps the penalty differentiable with
    respect to the parameters of ``fn``."""
    inputs = inputs.detach().requires_grad_(True)
    outputs = fn(inputs)
    (grad,) = torch.autograd.grad(outputs.sum(), inputs, create_graph=True)
    return (((grad + _NORM_EPS).norm(dim=-1) - target_norm) ** 2).mean(-1)
