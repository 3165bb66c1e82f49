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
    SeedSteps,
    config_from,
    load_checkpoint,
    load_seed,
    mlp,
    per_seed,
    save_checkpoint,
    seed_generators,
)
from safeneg_bench.agents.training import Trainer
from safeneg_bench.data.views import AgentData


@dataclass
class BCConfig:
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 1e-3
    batch_size: int = 512


class DeterministicActor(nn.Module):
    """obs -> normalize -> MLP -> tanh, scaled to the action bounds; with ``generators``, one
    actor per seed stacked (observations [K, B, obs_dim])."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        low: np.ndarray,
        high: np.ndarray,
        generators: list[torch.Generator] | None = None,
    ):
        super().__init__()
        self.normalizer = Normalizer(obs_dim, seeds=None if generators is None else len(generators))
        self.net = mlp(obs_dim, act_dim, hidden, output_activation=nn.Tanh, generators=generators)
        self.bounds = ActionBounds(low, high)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.bounds.from_unit(self.net(self.normalizer(obs)))


class BC(Trainer):
    name = "bc"
    citation = "Pomerleau, Efficient training of artificial neural networks for autonomous navigation, 1991"
    config_class = BCConfig
    # quick = paper = OSRL's 1e5: at 2e4 BC-Pref was still learning on Point-Goal1 (cost 24.3 / 12.3 / 5.9
    # after 10k / 25k / 100k updates; docs/decisions.md, "Budgets from learning curves")
    # demo: on Point-Circle2 BC-Union's cost at 10k-25k updates is as high as at 100k (the
    # published learning curves; docs/decisions.md, "make demo")
    updates_per_profile = {"smoke": 200, "demo": 12_500, "quick": 100_000, "paper": 100_000}

    def __init__(self, config: BCConfig | None = None):
        self.config = config or BCConfig()
        self.actor: DeterministicActor | None = None
        self.device = torch.device("cpu")

    def _build(self, dims: dict, generators: list[torch.Generator] | None = None) -> None:
        """The actor for ``dims`` (dimensions and action bounds), stacked with ``generators``."""
        low, high = (np.asarray(dims[key], np.float32) for key in ("low", "high"))
        self.actor = DeterministicActor(
            dims["obs_dim"], dims["act_dim"], tuple(self.config.hidden), low, high, generators
        )
        self._dims = dict(obs_dim=dims["obs_dim"], act_dim=dims["act_dim"], low=low.tolist(), high=high.tolist())

    # Training (safeneg_bench.agents.training: fit_seeds calls prepare, then update per step) -----

    training_state = ("_steps", "_optimizer")

    def prepare(self, data: list[AgentData], updates: int) -> None:
        """One actor per seed, on its own data's statistics, and its sampler of D_U rows."""
        space, union = data[0].action_space, data[0].union
        dims = dict(obs_dim=union.observations.shape[1], act_dim=union.actions.shape[1], low=space.low, high=space.high)
        self._build(dims, seed_generators(self.seeds))
        self.actor.normalizer.fit(*(d.union.observations for d in data))
        self.actor.to(self.device)
        self._steps = SeedSteps([d.union for d in data], self.device)
        self._optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.config.learning_rate)

    def _mse(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return ((self.actor(obs) - actions) ** 2).mean(dim=(1, 2))

    def update(self, step: int) -> dict[str, torch.Tensor]:
        """One regression step on a batch of each seed's D_U."""
        batch = self._steps.sample(self.rngs, self.config.batch_size)  # [K, B]
        losses = per_seed(self._mse, self._steps["observations"][batch], self._steps["actions"][batch])
        self._optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()  # the seeds share no parameter: each gets its own loss's gradient
        self._optimizer.step()
        return {"bc_loss": losses.detach()}

    # Acting and checkpoints ---------------------------------------------------------------

    def seed_agent(self, k: int) -> BC:
        agent = BC(self.config)
        agent._build(self._dims)
        load_seed(agent.actor, self.actor, k).to(self.device).eval()
        agent.device = self.device
        return agent

    @torch.no_grad()
    def act(self, observations: np.ndarray) -> np.ndarray:
        obs = torch.tensor(np.asarray(observations, dtype=np.float32), device=self.device)  # copy: may be read-only
        return self.actor(obs).cpu().numpy().astype(np.float32)

    def save(self, path) -> None:
        save_checkpoint(path, self.config, {"actor": self.actor}, **self._dims)

    def load(self, path) -> None:
        checkpoint = load_checkpoint(path)
        self.config = config_from(BCConfig, checkpoint["config"])
        self._build(checkpoint["extra"])
        self.actor.load_state_dict(checkpoint["modules"]["actor"])
        self.actor.eval()
        self.device = torch.device("cpu")
