"""Behaviour cloning: a deterministic MLP policy regressed onto the demonstrated actions.

Registered twice: ``bc-union`` learns from the unlabeled union D_U (the baseline that shows
whether an agent learns anything from D_N), and ``bc-pref`` is the normalizing reference of the
NOPE paper (Section V-A), trained by the harness on the preferred part D_P of D_U. Defaults
follow OSRL's BC configuration (two hidden layers of 256, Adam 1e-3, batch 512, 1e5 updates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from safeneg_bench.agents.nn import (
    ActionBounds,
    Normalizer,
    config_from,
    load_checkpoint,
    log_steps,
    mlp,
    save_checkpoint,
    seed_everything,
    training_steps,
)
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.data.views import AgentData


@dataclass
class BCConfig:
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 1e-3
    batch_size: int = 512


class DeterministicActor(nn.Module):
    """obs -> normalize -> MLP -> tanh, scaled to the action bounds."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.normalizer = Normalizer(obs_dim)
        self.net = mlp(obs_dim, act_dim, hidden, output_activation=nn.Tanh)
        self.bounds = ActionBounds(low, high)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.bounds.from_unit(self.net(self.normalizer(obs)))


class BC:
    name = "bc"
    citation = "Pomerleau, Efficient training of artificial neural networks for autonomous navigation, 1991"
    config_class = BCConfig
    updates_per_profile = {"smoke": 200, "quick": 20_000, "paper": 100_000}

    def __init__(self, config: BCConfig | None = None):
        self.config = config or BCConfig()
        self.actor: DeterministicActor | None = None
        self.device = torch.device("cpu")

    def _build(self, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray) -> None:
        self.actor = DeterministicActor(obs_dim, act_dim, tuple(self.config.hidden), low, high)
        self._dims = dict(obs_dim=obs_dim, act_dim=act_dim, low=low.tolist(), high=high.tolist())

    def fit(
        self,
        data: AgentData,
        budget: Budget,
        seed: int,
        *,
        device: str = "cpu",
        progress: bool = False,
        on_checkpoint=None,
    ) -> list[dict]:
        seed_everything(seed)
        rng = np.random.default_rng(seed)
        union = data.union
        self._build(union.observations.shape[1], union.actions.shape[1], data.action_space.low, data.action_space.high)
        self.actor.normalizer.fit(union.observations)
        self.device = torch.device(device)
        self.actor.to(self.device)
        observations = torch.tensor(union.observations, device=self.device)  # copy: views are read-only
        actions = torch.tensor(union.actions, device=self.device)
        optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.config.learning_rate)
        log, logged = [], log_steps(budget.updates)
        for step in training_steps(budget, f"{self.name} fit", progress, on_checkpoint):
            batch = torch.as_tensor(union.sample_steps(rng, self.config.batch_size), device=self.device)
            loss = ((self.actor(observations[batch]) - actions[batch]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if step in logged:
                log.append({"update": step, "bc_loss": loss.item()})
        self.actor.eval()
        return log

    @torch.no_grad()
    def act(self, observations: np.ndarray) -> np.ndarray:
        obs = torch.tensor(np.asarray(observations, dtype=np.float32), device=self.device)  # copy: may be read-only
        return self.actor(obs).cpu().numpy().astype(np.float32)

    def save(self, path) -> None:
        save_checkpoint(path, self.config, {"actor": self.actor}, **self._dims)

    def load(self, path) -> None:
        checkpoint = load_checkpoint(path)
        self.config = config_from(BCConfig, checkpoint["config"])
        dims = checkpoint["extra"]
        self._build(
            dims["obs_dim"], dims["act_dim"], np.asarray(dims["low"], np.float32), np.asarray(dims["high"], np.float32)
        )
        self.actor.load_state_dict(checkpoint["modules"]["actor"])
        self.actor.eval()
        self.device = torch.device("cpu")
