"""DWBC: Discriminator-Weighted Behavioral Cloning (Xu, Zhan, Yin and Qin, ICML 2022,
arXiv:2207.10050), with the non-preferred set D_N as the discriminator's known set.

The NOPE paper (Section V-A) uses DWBC as "weighted behavior cloning; the weights are learnt via
a discriminator trained via non-preferred learning". What is implemented, and where it comes from
(equations are named by content: the stored paper text available to us did not show equation
numbers; the code is the authors' repository github.com/ryanxhr/DWBC, algos/DWBC.py and main.py):

1. A discriminator d(s, a, log pi(a|s)) in [0.1, 0.9] (sigmoid, then clipped as in the authors'
   code). Its input log pi is the per-dimension log-likelihood of the current policy, detached,
   clipped to [-20, 10] and rescaled to [0, 1] (the authors' latest code); (s, a) and log pi go
   through separate 128-unit branches, then a 256-unit layer (the authors' architecture).
2. The positive-unlabeled (PU) discriminator loss of DWBC, with eta the share of the known class
   inside the unlabeled set,
       L_d = eta E_K[-log d] + E_U[-log(1 - d)] - eta E_K[-log(1 - d)],
   written, as in the authors' code, divided by eta. DWBC's known set K is expert data; here
   K = D_N, so d(s, a) estimates the posterior that a D_U sample is non-preferred and
   g = 1 - d the posterior that it is preferred (eta = 0.5: half of D_U is non-preferred in
   the authors' default and in this benchmark's default split).
3. The policy loss. DWBC's is
       alpha E_K[-log pi] - E_K[(eta / (g (1 - g)) + 1)(-log pi)] + E_U[(1/(1 - g) - 1)(-log pi)]
   with g the expert posterior, the unlabeled weight set to 0 where g < 0.5 (authors' code; the
   "+1" on the known side is also theirs). With D_N known there is no known-good set to clone,
   and cloning D_N is exactly what must not happen, so the two sides are adapted as follows:
   - expert side: the expectation over preferred data E_P[.] is estimated from D_U by the PU
     importance weight p_P(s,a) / p_U(s,a) = (1 - d) / (1 - eta), so the expert-side weight
     alpha - 1 - eta / (d (1 - d)) multiplies D_U samples in proportion to how preferred they
     look (d (1 - d) is symmetric, so the correction keeps its form);
   - rest side: the unlabeled odds weight 1/(1 - g) - 1 with g = 1 - d becomes 1/d - 1, zero
     where the discriminator calls the sample non-preferred (d > 0.5), the authors' gate.
   Hence one weighted BC on D_U,
       w(d) = (1 - d) / (1 - eta) * (alpha - 1 - eta / (d (1 - d))) + [d <= 0.5] (1/d - 1),
   decreasing in d, and D_N never enters the policy loss. alpha = 7.5 keeps the expert-side
   factor positive on the whole clip range (it needs alpha > 1 + eta / 0.09 = 6.56), the same
   role the clip and alpha play in DWBC. Weights are detached, as in the authors' code.

Departures from the authors' code: the discriminator's PU loss and policy loss use D_N as the
known set (above); observation statistics come from D_N and D_U together (theirs: expert and
other data together, the same thing in their setting); log-probabilities use the exact tanh
Jacobian (theirs: torch's TanhTransform, identical). Defaults are the authors' latest code:
alpha 7.5, eta 0.5, Adam 1e-4 for both networks, policy weight decay 0.005, batch 256 from each
set, discriminator updated every 100th iteration, 256x256 policy, 5e5 iterations (main.py).
Schedule: the discriminator gets the authors' 5e5 / 100 = 5,000 updates whatever the budget
(every ``updates // discriminator_updates``-th iteration, at least every one): every 100th of
a 50,000-update budget left it 500 updates and under-fit (AUC 0.74 against 0.875 after 5,000;
measured in docs/decisions.md, "Budgets from learning curves").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from safeneg_bench.agents.nn import SeedSteps, linear, load_seed, per_seed, seed_generators
from safeneg_bench.agents.policies import ActorAgent, TanhGaussianActor, weighted_bc_loss
from safeneg_bench.data.views import AgentData, Trajectories


@dataclass
class DWBCConfig:
    alpha: float = 7.5
    eta: float = 0.5  # share of non-preferred samples in D_U assumed by the PU loss
    learning_rate: float = 1e-4  # policy and discriminator
    policy_weight_decay: float = 0.005
    batch_size: int = 256  # from D_N and from D_U each
    discriminator_updates: int = 5_000  # authors: every 100th of 5e5 iterations
    actor_hidden: tuple[int, ...] = (256, 256)
    discriminator_branch: int = 128  # width of the (s, a) branch and of the log pi branch
    discriminator_hidden: int = 256
    discriminator_clip: tuple[float, float] = (0.1, 0.9)
    log_pi_range: tuple[float, float] = (-20.0, 10.0)
    mean_clip: float = 9.0
    action_eps: float = 1e-7


class Discriminator(nn.Module):
    """d(s, a, log pi) = clip(sigmoid(f([relu(W1 [s; a]); relu(W2 log pi)])), 0.1, 0.9).
    Observations arrive normalized (the actor's normalizer), log pi already rescaled. With
    ``generators``, one discriminator per seed stacked (inputs [K, B, ...])."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        branch: int,
        hidden: int,
        clip: tuple[float, float],
        generators: list[torch.Generator] | None = None,
    ):
        super().__init__()
        self.state_action = linear(obs_dim + act_dim, branch, generators=generators)
        self.log_pi = linear(act_dim, branch, generators=generators)
        self.head = nn.Sequential(
            nn.ReLU(),
            linear(2 * branch, hidden, generators=generators),
            nn.ReLU(),
            linear(hidden, 1, generators=generators),
        )
        self.low, self.high = clip

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, log_pi: torch.Tensor) -> torch.Tensor:
        features = torch.cat([self.state_action(torch.cat([obs, actions], -1)), self.log_pi(log_pi)], -1)
        return torch.sigmoid(self.head(features)).squeeze(-1).clamp(self.low, self.high)


def rescale_log_pi(log_pi: torch.Tensor, log_pi_range: tuple[float, float]) -> torch.Tensor:
    """Detached per-dimension log pi, clipped and mapped to [0, 1] (authors' latest code)."""
    low, high = log_pi_range
    return (log_pi.detach().clamp(low, high) - low) / (high - low)


def pu_loss(d_known: torch.Tensor, d_unlabeled: torch.Tensor, eta: float) -> torch.Tensor:
    """(eta E_K[-log d] + E_U[-log(1 - d)] - eta E_K[-log(1 - d)]) / eta, K = D_N; the
    expectations over the last axis (one loss per seed of a stack)."""
    return (-torch.log(d_known) - torch.log(1 - d_unlabeled) / eta + torch.log(1 - d_known)).mean(-1)


def policy_weights(d: torch.Tensor, alpha: float, eta: float) -> torch.Tensor:
    """BC weight of a D_U sample whose non-preferred score is d (module docstring, item 3)."""
    d = d.detach()
    expert_side = (1 - d) / (1 - eta) * (alpha - 1 - eta / (d * (1 - d)))
    rest_side = torch.where(d > 0.5, torch.zeros_like(d), 1 / d - 1)
    return expert_side + rest_side


class DWBC(ActorAgent):
    name = "dwbc"
    citation = (
        "Xu, Zhan, Yin and Qin, Discriminator-Weighted Offline Imitation Learning from Suboptimal "
        "Demonstrations, ICML 2022"
    )
    config_class = DWBCConfig
    # smoke: seconds; quick: minutes on one CPU core; paper: the authors' main.py (max_timesteps 5e5).
    updates_per_profile = {"smoke": 200, "quick": 50_000, "paper": 500_000}

    @staticmethod
    def schedule(config: DWBCConfig, updates: int) -> dict[str, int]:
        """What a budget of ``updates`` means for the discriminator (module docstring, Schedule)."""
        return {"discriminator_every": max(1, updates // config.discriminator_updates)}

    def __init__(self, config: DWBCConfig | None = None):
        self.config = config or DWBCConfig()
        self.actor: TanhGaussianActor | None = None
        self.discriminator: Discriminator | None = None
        self.device = torch.device("cpu")

    # Training (safeneg_bench.agents.training: fit_seeds calls prepare, then update per step) -----

    training_state = ("_parts", "_policy_opt", "_disc_opt", "_every", "_disc_loss")

    def prepare(self, data: list[AgentData], updates: int) -> None:
        """One actor and discriminator per seed, on its own data's statistics, and their samplers."""
        cfg = self.config
        generators = seed_generators(self.seeds)
        space, union = data[0].action_space, data[0].union
        obs_dim, act_dim = union.observations.shape[1], union.actions.shape[1]
        self.actor = TanhGaussianActor(
            obs_dim,
            act_dim,
            cfg.actor_hidden,
            space.low,
            space.high,
            mean_clip=cfg.mean_clip,
            action_eps=cfg.action_eps,
            generators=generators,
        )
        self.actor.normalizer.fit(*(np.concatenate([d.non_preferred.observations, d.union.observations]) for d in data))
        self.discriminator = Discriminator(
            obs_dim, act_dim, cfg.discriminator_branch, cfg.discriminator_hidden, cfg.discriminator_clip, generators
        )
        self.actor.to(self.device)
        self.discriminator.to(self.device)
        self._parts = {
            "N": SeedSteps([d.non_preferred for d in data], self.device),
            "U": SeedSteps([d.union for d in data], self.device),
        }
        self._policy_opt = torch.optim.Adam(
            self.actor.parameters(), lr=cfg.learning_rate, weight_decay=cfg.policy_weight_decay
        )
        self._disc_opt = torch.optim.Adam(self.discriminator.parameters(), lr=cfg.learning_rate)
        self._every = self.schedule(cfg, updates)["discriminator_every"]
        self._disc_loss = torch.full((len(self.seeds),), float("nan"))  # logged before its first update

    def _batch(self, key: str) -> list[torch.Tensor]:
        """A batch of each seed's rows of D_N or D_U: observations and actions, [K, B, ...]."""
        part = self._parts[key]
        rows = part.sample(self.rngs, self.config.batch_size)
        return [part["observations"][rows], part["actions"][rows]]

    def _score(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """d and log pi of a seed's batch, [1, B] each."""
        log_pi = self.actor.log_prob_per_dim(obs, act)
        d = self.discriminator(self.actor.normalizer(obs), act, rescale_log_pi(log_pi, self.config.log_pi_range))
        return d, log_pi.sum(-1)

    def _losses(self, union_obs, union_act, neg_obs=None, neg_act=None) -> dict[str, torch.Tensor]:
        """One seed's policy loss (item 3; and, given D_N rows, discriminator loss, item 2), [1]
        each. The weights are detached: the discriminator's step leaves them as they are."""
        cfg = self.config
        d_union, log_pi_union = self._score(union_obs, union_act)
        weights = policy_weights(d_union, cfg.alpha, cfg.eta)
        out = {
            "policy": weighted_bc_loss(log_pi_union, weights),
            "weight_mean": weights.mean(-1),
            "weight_std": weights.std(-1),
        }
        if neg_obs is not None:
            out["discriminator"] = pu_loss(self._score(neg_obs, neg_act)[0], d_union, cfg.eta)
        return out

    def update(self, step: int) -> dict[str, torch.Tensor]:
        """A discriminator step on every ``every``-th update (1-based count; schedule), then a
        policy step."""
        union = self._batch("U")
        # D_N enters nothing but the discriminator's loss, so it is sampled only when that learns.
        learns = step % self._every == 0
        out = per_seed(self._losses, *union, *(self._batch("N") if learns else ()))
        if learns:
            self._disc_opt.zero_grad(set_to_none=True)
            out["discriminator"].sum().backward()  # [K]: the seeds share no parameter
            self._disc_opt.step()
            self._disc_loss = out["discriminator"].detach()
        policy_loss = out["policy"]
        self._policy_opt.zero_grad(set_to_none=True)
        policy_loss.sum().backward()
        self._policy_opt.step()
        return {
            "policy_loss": policy_loss.detach(),
            "discriminator_loss": self._disc_loss,
            "weight_mean": out["weight_mean"],
            "weight_std": out["weight_std"],
        }

    # Weights and seeds -----------------------------------------------------------------------

    def seed_agent(self, k: int) -> DWBC:
        """Seed k of a stacked fit, with its discriminator (training_weights); its checkpoint holds
        the actor alone, which alone acts."""
        agent = super().seed_agent(k)
        cfg, spec = self.config, self.actor.spec
        single = Discriminator(
            spec["obs_dim"], spec["act_dim"], cfg.discriminator_branch, cfg.discriminator_hidden, cfg.discriminator_clip
        )
        agent.discriminator = load_seed(single, self.discriminator, k).to(self.device).eval()
        return agent

    @torch.no_grad()
    def training_weights(self, samples: Trajectories) -> dict[str, np.ndarray]:
        """The BC weight w(d) of each step of ``samples`` (D_U trajectories; the protocol's
        optional method) under the trained discriminator and actor (module docstring, item 3),
        and its energy, the preferred posterior g = 1 - d that the weight increases with. Needs
        the discriminator: after fit, not after load (checkpoints hold the actor alone)."""
        if self.discriminator is None:
            raise ValueError("training_weights needs the discriminator: fit the agent (checkpoints hold the actor)")
        scores = []
        for start in range(0, samples.num_steps, 65536):  # bounded memory on a whole D_U
            obs, act = (
                torch.tensor(np.asarray(x[start : start + 65536], np.float32), device=self.device)  # copies
                for x in (samples.observations, samples.actions)
            )
            scores.append(self._score(obs, act)[0])
        d = torch.cat(scores)
        weights = policy_weights(d, self.config.alpha, self.config.eta)
        return {"weights": weights.double().cpu().numpy(), "energies": (1 - d).double().cpu().numpy()}
