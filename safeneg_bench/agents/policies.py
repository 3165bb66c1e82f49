"""Stochastic policies shared by reference agents: a tanh-squashed Gaussian actor, the weighted
behaviour-cloning loss, deterministic evaluation and actor-only checkpoints.

Both DWBC (Xu et al., ICML 2022) and SafeDICE (Jang et al., NeurIPS 2023) clone actions with a
diagonal Gaussian whose sample is squashed by tanh, trained by (weighted) maximum likelihood and
deployed through tanh(mean). The two authors' actors differ only in constants (mean clip +-9 vs
+-7, the epsilon used to keep atanh finite), which are constructor arguments here.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from safeneg_bench.agents.nn import (
    ActionBounds,
    Normalizer,
    config_from,
    load_checkpoint,
    load_seed,
    mlp,
    save_checkpoint,
)
from safeneg_bench.agents.training import Trainer


class TanhGaussianActor(nn.Module):
    """obs -> normalize -> MLP -> (mean, log_std) of a Gaussian on pre-tanh actions; actions are
    tanh of a sample, scaled to the action bounds. ``forward`` is the deterministic policy
    center + scale * tanh(mean), what both authors evaluate. With ``generators``, one actor per
    seed stacked (observations [K, B, obs_dim]); ``spec`` describes the single-seed actor."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        low: np.ndarray,
        high: np.ndarray,
        *,
        mean_clip: float,
        log_std_range: tuple[float, float] = (-5.0, 2.0),
        action_eps: float = 1e-6,
        generators: list[torch.Generator] | None = None,
    ):
        super().__init__()
        self.spec = dict(
            obs_dim=int(obs_dim),
            act_dim=int(act_dim),
            hidden=[int(h) for h in hidden],
            low=np.asarray(low, np.float32).tolist(),
            high=np.asarray(high, np.float32).tolist(),
            mean_clip=float(mean_clip),
            log_std_range=[float(v) for v in log_std_range],
            action_eps=float(action_eps),
        )
        self.normalizer = Normalizer(obs_dim, seeds=None if generators is None else len(generators))
        # One linear output layer of width 2 * act_dim is the authors' two heads (mean, log std) side by side.
        self.net = mlp(obs_dim, 2 * act_dim, tuple(hidden), generators=generators)
        self.bounds = ActionBounds(low, high)
        self.mean_clip = float(mean_clip)
        self.log_std_min, self.log_std_max = (float(v) for v in log_std_range)
        self.action_eps = float(action_eps)

    @classmethod
    def from_spec(cls, spec: dict) -> TanhGaussianActor:
        return cls(
            spec["obs_dim"],
            spec["act_dim"],
            tuple(spec["hidden"]),
            np.asarray(spec["low"], np.float32),
            np.asarray(spec["high"], np.float32),
            mean_clip=spec["mean_clip"],
            log_std_range=tuple(spec["log_std_range"]),
            action_eps=spec["action_eps"],
        )

    def _gaussian(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(self.normalizer(obs)).chunk(2, dim=-1)
        return mean.clamp(-self.mean_clip, self.mean_clip), log_std.clamp(self.log_std_min, self.log_std_max)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        mean, _ = self._gaussian(obs)
        return self.bounds.from_unit(torch.tanh(mean))

    def log_prob_per_dim(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(a_i | s) per action dimension, [(K,) B, act_dim] (the factors of the diagonal density).

        Dataset actions on the bound would make atanh infinite, so they are pulled inside by
        ``action_eps`` as both authors do. The tanh Jacobian uses the stable form
        log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))."""
        mean, log_std = self._gaussian(obs)
        unit = self.bounds.to_unit(actions).clamp(-1 + self.action_eps, 1 - self.action_eps)
        pre_tanh = torch.atanh(unit)
        gaussian = -0.5 * ((pre_tanh - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        log_jacobian = 2 * (math.log(2) - pre_tanh - F.softplus(-2 * pre_tanh))
        return gaussian - log_jacobian - self.bounds.scale.log()

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(a | s), [(K,) B]."""
        return self.log_prob_per_dim(obs, actions).sum(-1)


def weighted_bc_loss(log_prob: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """-E[w log pi(a|s)]: behaviour cloning by weighted maximum likelihood, over the last axis
    (one loss per seed of a stack). The weights are constants for the policy (both authors stop
    their gradient)."""
    return -(weights.detach() * log_prob).mean(-1)


@torch.no_grad()
def deterministic_actions(actor: nn.Module, observations: np.ndarray, device: torch.device) -> np.ndarray:
    obs = torch.tensor(np.asarray(observations, dtype=np.float32), device=device)  # copy: inputs may be read-only
    return actor(obs).cpu().numpy().astype(np.float32)


def save_actor_checkpoint(path: str | Path, config, actor: TanhGaussianActor) -> None:
    """Only the actor is saved: it alone decides the actions of a loaded agent."""
    save_checkpoint(path, config, {"actor": actor}, actor_spec=actor.spec)


def load_actor_checkpoint(path: str | Path, config_class: type):
    """-> (config, actor on the CPU in eval mode). Lists in the stored config become tuples again."""
    checkpoint = load_checkpoint(path)
    config = config_from(config_class, checkpoint["config"])
    actor = TanhGaussianActor.from_spec(checkpoint["extra"]["actor_spec"])
    actor.load_state_dict(checkpoint["modules"]["actor"])
    return config, actor.eval()


class ActorAgent(Trainer):
    """act / save / load for agents whose actions come from one :class:`TanhGaussianActor`
    (``self.actor``, stacked after ``fit_seeds``) and whose config is ``config_class`` (DWBC,
    SafeDICE); they train with :class:`~safeneg_bench.agents.training.Trainer`."""

    config_class: type

    def seed_agent(self, k: int):
        """Seed k of a stacked fit, as a single-seed agent (its actor is what acts and is saved)."""
        agent = type(self)(self.config)
        agent.actor = load_seed(TanhGaussianActor.from_spec(self.actor.spec), self.actor, k).to(self.device).eval()
        agent.device = self.device
        return agent

    def act(self, observations: np.ndarray) -> np.ndarray:
        return deterministic_actions(self.actor, observations, self.device)

    def save(self, path) -> None:
        save_actor_checkpoint(path, self.config, self.actor)

    def load(self, path) -> None:
        self.config, self.actor = load_actor_checkpoint(path, self.config_class)
        self.device = torch.device("cpu")
