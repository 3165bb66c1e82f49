"""SafeDICE: offline safe imitation learning with non-preferred demonstrations (Jang, Kim, Lee,
Sohn, Kim, Lee and Lee, NeurIPS 2023), following the authors' TensorFlow code
(github.com/jys5609/SafeDICE: algorithms/safedice.py, algorithms/utils.py, main_safetygym.py,
config/safedice_config.py). Equations are named by content below: the stored text we could check
did not show the paper's equation numbers.

SafeDICE imitates the stationary distribution d_target = (d_U - alpha d_N) / (1 - alpha): the
unlabeled data with the non-preferred part taken out. Its pieces, in training order:

1. Discriminator pretraining (the authors' first phase). c(s, a) is a logit separating D_N
   ("real") from D_U ("fake"): minimax GAN loss E_N[-log sigma(c)] + E_U[-log(1 - sigma(c))]
   plus 10 x a WGAN-GP penalty (||grad c|| - 1)^2 on points interpolated between D_N and D_U
   samples and between two D_U samples. At the optimum sigma(c) = d_N / (d_N + d_U).
2. alpha, the largest mixture weight for which d_target stays a distribution on D_U:
   alpha = min over D_U of (1/sigma(c) - 1) (= exp(-c)), capped at 1, minus 1e-5 (the
   authors' ``find_alpha``, whose running minimum starts at 1).
3. The reward log(d_target / d_U) = log[(1 - (1 + alpha) sigma(c)) / ((1 - alpha)(1 - sigma(c)))],
   standardized by its mean and standard deviation over all of D_U (the authors'
   ``reward_statistics``, including its clip of the numerator at 1e-10). The discriminator is
   frozen from here on (the authors compute but never apply its gradient in ``update``), so the
   reward of each D_U row is computed once.
4. The DICE dual on nu(s): logsumexp over the batch of adv = r + gamma nu(s') - nu(s), plus
   (1 - gamma) E[nu(s0)], plus 1e-6 x E||grad nu||^2 on D_U states and on states and next
   states interpolated between D_N and D_U.
5. Weighted BC on D_U with w = exp(adv - 1) / mean_batch(exp(adv - 1)), weights detached.

Networks (authors'): two hidden layers of 256, ReLU, He-normal kernels; c and nu have no bias in
their output layer; tanh-Gaussian actor with mean clipped to +-7 and log std to [-5, 2].
Adam 1e-4 for c and nu, 1e-5 for the actor; batch 512 from each set; gamma 0.99; 1e5
pretraining iterations, then 1e6 (main_safetygym.py, safedice_config.py).

Departures, and why:
- Terminals: adv uses gamma (1 - terminal) nu(s'). The authors' update has no mask, but their
  Safety-Gym data has no terminal states (fixed 1000-step episodes), so on their data the two
  agree; here Walker2d and Ant episodes can end in a terminal state, whose value is 0.
  Time-limit cuts (timeouts) are not terminals and keep the bootstrap, as in their code.
- s0: drawn uniformly among the first observations of D_U's trajectories
  (``Trajectories.starts``); the authors draw from a per-step copy of each trajectory's initial
  state, the same distribution when all trajectories have one length, as theirs do.
- Observations are standardized with D_N and D_U statistics before every network (the
  authors feed raw Safety-Gym observations). The gradient penalties are defined on input scale;
  standardizing keeps their weights meaningful across tasks whose raw scales differ by orders
  of magnitude.
- He-normal here is PyTorch's untruncated ``kaiming_normal_``; Keras' is truncated.
- The budget is split between the phases in the authors' proportion (1 : 10).
- Schedule: with fewer policy updates than the authors' 1e6 the actor's learning rate grows in
  proportion (rate x updates constant), to at most 1e-3: 1e-3 for the quick profile's 10,000.
  At the authors' 1e-5 the quick actor is barely fitted (Walker2d return 62 against 1,541 at
  1e-3; docs/decisions.md, "Budgets from learning curves").

Checkpoints hold the actor, which alone acts, and what ``dice_weights`` needs besides: the
discriminator, nu, alpha and the reward's mean and std, so that a loaded agent weighs
transitions as the fitted one did. A checkpoint of the actor alone (SafeDICE's earlier format)
loads and acts as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from safeneg_bench.agents.discriminators import gradient_penalty, interpolate
from safeneg_bench.agents.nn import (
    SeedSteps,
    StackedLinear,
    linear,
    load_checkpoint,
    load_seed,
    mlp,
    only_seed,
    per_seed,
    save_checkpoint,
    seed_generators,
)
from safeneg_bench.agents.policies import ActorAgent, TanhGaussianActor, weighted_bc_loss
from safeneg_bench.data.views import AgentData, Trajectories


@dataclass
class SafeDICEConfig:
    gamma: float = 0.99
    batch_size: int = 512  # from D_N, from D_U and of initial states each
    hidden: tuple[int, ...] = (256, 256)
    discriminator_lr: float = 1e-4
    nu_lr: float = 1e-4
    actor_lr: float = 1e-5  # at actor_lr_updates policy updates; scaled with the budget (schedule)
    actor_lr_updates: int = 1_000_000
    max_actor_lr: float = 1e-3
    discriminator_gp: float = 10.0
    nu_gp: float = 1e-6
    alpha_margin: float = 1e-5
    pretrain_fraction: float = 1 / 11  # authors: 1e5 discriminator iterations, then 1e6
    mean_clip: float = 7.0
    action_eps: float = float(np.finfo(np.float32).eps)


def normalized_weights(advantages: torch.Tensor) -> torch.Tensor:
    """w_i / mean(w) with w = exp(adv - 1): identical to B * softmax(adv), which is how it is
    computed, because exp overflows to inf (and the ratio to NaN) once an advantage passes ~88.
    Over the batch, the last axis (per seed in a stack)."""
    return advantages.shape[-1] * torch.softmax(advantages.detach(), dim=-1)


def _he_mlp(in_dim: int, hidden: tuple[int, ...], generators: list[torch.Generator] | None = None) -> nn.Sequential:
    """Scalar-output MLP without output bias, He-normal kernels, zero biases (authors' Critic);
    stacked, one per generator, with ``generators``."""
    net = mlp(in_dim, 1, hidden, generators=generators)
    net[-1] = linear(hidden[-1], 1, bias=False, generators=generators)
    _he_normal_(net, generators)
    return net


@torch.no_grad()
def _he_normal_(module: nn.Module, generators: list[torch.Generator] | None = None) -> None:
    """He-normal kernels, zero biases; a stacked layer's seed k drawn from ``generators[k]``."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
        elif isinstance(layer, StackedLinear):
            for weight, generator in zip(layer.weight, generators):
                weight.copy_(
                    nn.init.kaiming_normal_(torch.empty_like(weight), nonlinearity="relu", generator=generator)
                )
        else:
            continue
        if layer.bias is not None:
            nn.init.zeros_(layer.bias)


def safedice_alpha(logits: torch.Tensor, margin: float) -> float:
    """min(1, min over D_U of 1/sigmoid(c) - 1) - margin; 1/sigmoid(c) - 1 = exp(-c)."""
    return min(1.0, float(torch.exp(-logits).min())) - margin


def safedice_reward(logits: torch.Tensor, alpha: float) -> torch.Tensor:
    """log[(1 - (1 + alpha) sigmoid(c)) / ((1 - alpha)(1 - sigmoid(c)))], numerator clipped at 1e-10."""
    numerator = (1 - (1 + alpha) * torch.sigmoid(logits)).clamp(1e-10, 1)
    return torch.log(numerator) - np.log(1 - alpha) + F.softplus(logits)  # -log(1 - sigmoid(c)) = softplus(c)


class SafeDICE(ActorAgent):
    name = "safedice"
    citation = (
        "Jang, Kim, Lee, Sohn, Kim, Lee and Lee, SafeDICE: Offline Safe Imitation Learning with "
        "Non-Preferred Demonstrations, NeurIPS 2023"
    )
    config_class = SafeDICEConfig
    # smoke: seconds; quick: minutes on one CPU core; paper: the authors' 1e5 discriminator
    # pretraining iterations + 1e6 iterations (main_safetygym.py, config/safedice_config.py).
    updates_per_profile = {"smoke": 110, "quick": 11_000, "paper": 1_100_000}

    @staticmethod
    def schedule(config: SafeDICEConfig, updates: int) -> dict[str, float]:
        """Discriminator pretraining steps and the actor's learning rate for a budget of
        ``updates`` (module docstring, Schedule)."""
        pretrain = int(round(updates * config.pretrain_fraction))
        scaled = config.actor_lr * config.actor_lr_updates / max(1, updates - pretrain)
        return {"pretrain": pretrain, "actor_lr": min(config.max_actor_lr, max(config.actor_lr, scaled))}

    def __init__(self, config: SafeDICEConfig | None = None):
        self.config = config or SafeDICEConfig()
        self.actor: TanhGaussianActor | None = None
        self.discriminator: nn.Sequential | None = None
        self.nu: nn.Sequential | None = None
        self.device = torch.device("cpu")

    def _disc_input(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.actor.normalizer(obs), actions], -1)

    def _nu(self, obs: torch.Tensor) -> torch.Tensor:
        return self.nu(self.actor.normalizer(obs)).squeeze(-1)

    def _advantage(self, rewards, obs, next_obs, terminals) -> torch.Tensor:
        return rewards + self.config.gamma * (1 - terminals) * self._nu(next_obs) - self._nu(obs)

    @torch.no_grad()
    def _rewards(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Standardized reward of (s, a) under the frozen discriminator (item 3)."""
        logits = self.discriminator(self._disc_input(obs, actions)).squeeze(-1)
        return (safedice_reward(logits, self.alpha) - self.reward_mean) / self.reward_std

    # Training (safeneg_bench.agents.training: fit_seeds calls prepare, then update per step) -----

    training_state = ("_noise", "_N", "_U", "_disc_opt", "_nu_opt", "_actor_opt", "_pretrain", "_union_rewards")

    def prepare(self, data: list[AgentData], updates: int) -> None:
        """The networks of each seed, on its own data's statistics, their optimizers and samplers."""
        cfg = self.config
        init, self._noise = seed_generators(self.seeds), seed_generators(self.seeds)  # networks' draws apart
        space, union = data[0].action_space, data[0].union
        obs_dim, act_dim = union.observations.shape[1], union.actions.shape[1]
        self.actor = TanhGaussianActor(
            obs_dim,
            act_dim,
            cfg.hidden,
            space.low,
            space.high,
            mean_clip=cfg.mean_clip,
            action_eps=cfg.action_eps,
            generators=init,
        )
        _he_normal_(self.actor.net, init)
        self.actor.normalizer.fit(*(np.concatenate([d.non_preferred.observations, d.union.observations]) for d in data))
        self.discriminator = _he_mlp(obs_dim + act_dim, cfg.hidden, init)
        self.nu = _he_mlp(obs_dim, cfg.hidden, init)
        for module in (self.actor, self.discriminator, self.nu):
            module.to(self.device)
        keys = ("observations", "actions", "next_observations")
        self._N = SeedSteps([d.non_preferred for d in data], self.device, keys)
        self._U = SeedSteps([d.union for d in data], self.device, (*keys, "terminals"))
        self._disc_opt = torch.optim.Adam(self.discriminator.parameters(), lr=cfg.discriminator_lr)
        self._nu_opt = torch.optim.Adam(self.nu.parameters(), lr=cfg.nu_lr)
        schedule = self.schedule(cfg, updates)
        self._actor_opt = torch.optim.Adam(self.actor.parameters(), lr=schedule["actor_lr"])
        self._pretrain = schedule["pretrain"]
        self._reward_stats = ([float("nan")] * len(self.seeds),) * 3  # alpha, reward mean and std of each seed

    def _uniform(self) -> torch.Tensor:
        """U[0, 1) interpolation weights, [K, B, 1], seed k's from its own noise generator."""
        B = self.config.batch_size
        return torch.stack([torch.rand(B, 1, generator=g) for g in self._noise]).to(self.device)

    def _initial_states(self) -> torch.Tensor:
        """B rows of each seed's D_U trajectory starts, [K, B]."""
        U, B = self._U, self.config.batch_size
        rows = [p.starts[r.integers(0, len(p.starts), B)] + o for p, r, o in zip(U.parts, self.rngs, U.offsets)]
        return torch.as_tensor(np.stack(rows), device=self.device)

    def _discriminator_loss(self, neg_obs, neg_act, union_obs, union_act, u, order) -> torch.Tensor:
        """Item 1 for one seed's batch, [1]."""
        x_neg, x_union = self._disc_input(neg_obs, neg_act), self._disc_input(union_obs, union_act)
        shuffled = x_union.gather(1, order[..., None].expand_as(x_union))
        mixed = torch.cat([interpolate(x_neg, x_union, u), interpolate(shuffled, x_union, u)], dim=1)
        gan = F.softplus(-self.discriminator(x_neg)).mean((1, 2))
        gan = gan + F.softplus(self.discriminator(x_union)).mean((1, 2))
        return gan + self.config.discriminator_gp * gradient_penalty(self.discriminator, mixed, target_norm=1.0)

    def _main_losses(self, obs, actions, nxt, terminals, rewards, s0, neg_obs, neg_next, u) -> dict[str, torch.Tensor]:
        """Items 4-5 for one seed's batch, [1] each."""
        cfg = self.config
        adv = self._advantage(rewards, obs, nxt, terminals)
        norm = self.actor.normalizer
        smooth_at = torch.cat(
            [norm(obs), interpolate(norm(neg_obs), norm(obs), u), interpolate(norm(neg_next), norm(nxt), u)], dim=1
        )
        nu_loss = (
            torch.logsumexp(adv, -1)
            + (1 - cfg.gamma) * self._nu(s0).mean(-1)
            + cfg.nu_gp * gradient_penalty(self.nu, smooth_at, target_norm=0.0)
        )
        actor_loss = weighted_bc_loss(self.actor.log_prob(obs, actions), normalized_weights(adv))
        return {"nu_loss": nu_loss, "actor_loss": actor_loss}

    def update(self, step: int) -> dict[str, torch.Tensor]:
        """Discriminator pretraining (item 1) for the first ``pretrain`` updates; then, once, alpha
        and the rewards (items 2-3), and from there on nu and the actor (items 4-5)."""
        N, U, B = self._N, self._U, self.config.batch_size
        if step <= self._pretrain:  # item 1
            i_n, i_u = N.sample(self.rngs, B), U.sample(self.rngs, B)
            u = self._uniform()
            order = torch.stack([torch.randperm(B, generator=g) for g in self._noise]).to(self.device)
            loss = per_seed(
                self._discriminator_loss,
                N["observations"][i_n],
                N["actions"][i_n],
                U["observations"][i_u],
                U["actions"][i_u],
                u,
                order,
            )
            self._disc_opt.zero_grad(set_to_none=True)
            loss.sum().backward()  # [K]: the seeds share no parameter
            self._disc_opt.step()
            return {"discriminator_loss": loss.detach()}
        if step == self._pretrain + 1:  # items 2-3, over all of D_U, discriminator frozen from here on
            self._union_rewards = self._reward_table(U)
        # items 4-5
        i_u, i_n = U.sample(self.rngs, B), N.sample(self.rngs, B)
        s0 = U["observations"][self._initial_states()]
        losses = per_seed(
            self._main_losses,
            U["observations"][i_u],
            U["actions"][i_u],
            U["next_observations"][i_u],
            U["terminals"][i_u],
            self._union_rewards[i_u],
            s0,
            N["observations"][i_n],
            N["next_observations"][i_n],
            self._uniform(),
        )
        self._nu_opt.zero_grad(set_to_none=True)
        self._actor_opt.zero_grad(set_to_none=True)
        (losses["nu_loss"] + losses["actor_loss"]).sum().backward()  # disjoint parameters: one backward
        self._nu_opt.step()
        self._actor_opt.step()
        return {key: loss.detach() for key, loss in losses.items()}

    @torch.no_grad()
    def _reward_table(self, U: SeedSteps) -> torch.Tensor:
        """Items 2-3 for each seed over its whole D_U: alpha and the standardized reward of every
        row (aligned with U's rows); alpha and the reward statistics are kept per seed."""
        stats, rewards = [], []
        for k in range(len(U.parts)):
            with only_seed(k):  # a seed's own rows alone, as a stack of one passes over them
                seed_logits = torch.cat(
                    [
                        self.discriminator(self._disc_input(U["observations"][r], U["actions"][r])).squeeze(-1)
                        for r in U.rows(k).split(8192, dim=1)
                    ],
                    dim=1,
                )[0]
            alpha = safedice_alpha(seed_logits, self.config.alpha_margin)
            raw = safedice_reward(seed_logits, alpha)
            mean, std = float(raw.mean()), float(raw.std(correction=0))
            stats.append((alpha, mean, std))
            rewards.append((raw - mean) / std)
        self._reward_stats = tuple(list(values) for values in zip(*stats))
        return torch.cat(rewards)

    # Weights, seeds and checkpoints ---------------------------------------------------------

    @torch.no_grad()
    def dice_weights(
        self, observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray, terminals: np.ndarray
    ) -> np.ndarray:
        """The BC weights exp(adv - 1) / mean of a fitted or loaded agent on a batch of transitions."""
        advantages = self._dice_advantages(observations, actions, next_observations, terminals)
        return normalized_weights(advantages).cpu().numpy()

    def _dice_advantages(self, observations, actions, next_observations, terminals) -> torch.Tensor:
        """adv = r + gamma (1 - terminal) nu(s') - nu(s) of a batch of transitions (items 3-4)."""
        if self.nu is None:
            raise ValueError(
                "dice_weights needs the discriminator and nu: fit the agent, or load a checkpoint that"
                " holds them (one of the actor alone, as SafeDICE saved them before, only acts)"
            )
        obs, act, nxt, term = (
            torch.tensor(np.asarray(x, np.float32), device=self.device)  # copies: the inputs may be read-only
            for x in (observations, actions, next_observations, terminals)
        )
        return self._advantage(self._rewards(obs, act), obs, nxt, term)

    @torch.no_grad()
    def training_weights(self, samples: Trajectories) -> dict[str, np.ndarray]:
        """dice_weights of every transition of ``samples`` (D_U trajectories; the protocol's
        optional method) as one batch, and their energies, the advantages the weights are the
        softmax of. A loaded agent computes them too (its checkpoint holds nu and the discriminator)."""
        advantages = torch.cat(
            [
                self._dice_advantages(
                    *(
                        x[start : start + 65536]
                        for x in (samples.observations, samples.actions, samples.next_observations, samples.terminals)
                    )
                )
                for start in range(0, samples.num_steps, 65536)  # bounded memory on a whole D_U
            ]
        ).double()
        return {"weights": normalized_weights(advantages).cpu().numpy(), "energies": advantages.cpu().numpy()}

    def seed_agent(self, k: int) -> SafeDICE:
        """Seed k of a stacked fit, with its discriminator, nu and reward statistics (dice_weights)."""
        agent = super().seed_agent(k)
        obs_dim, act_dim = self.actor.spec["obs_dim"], self.actor.spec["act_dim"]
        hidden = tuple(self.config.hidden)
        agent.discriminator = load_seed(_he_mlp(obs_dim + act_dim, hidden), self.discriminator, k).to(self.device)
        agent.nu = load_seed(_he_mlp(obs_dim, hidden), self.nu, k).to(self.device)
        agent.alpha, agent.reward_mean, agent.reward_std = (values[k] for values in self._reward_stats)
        return agent

    def save(self, path) -> None:
        """The actor, which acts, and what dice_weights needs besides: the frozen discriminator,
        nu, and alpha with the reward's mean and std (items 2-3)."""
        if self.nu is None:  # loaded from a checkpoint of the actor alone
            return super().save(path)
        save_checkpoint(
            path,
            self.config,
            {"actor": self.actor, "discriminator": self.discriminator, "nu": self.nu},
            actor_spec=self.actor.spec,
            reward=[self.alpha, self.reward_mean, self.reward_std],
        )

    def load(self, path) -> None:
        """A checkpoint of the actor alone (as older ones are) acts; dice_weights then refuses."""
        super().load(path)
        checkpoint = load_checkpoint(path)
        self.discriminator = self.nu = None
        if "nu" in checkpoint["modules"]:
            obs_dim, act_dim = self.actor.spec["obs_dim"], self.actor.spec["act_dim"]
            hidden = tuple(self.config.hidden)
            self.discriminator, self.nu = _he_mlp(obs_dim + act_dim, hidden), _he_mlp(obs_dim, hidden)
            for key in ("discriminator", "nu"):
                getattr(self, key).load_state_dict(checkpoint["modules"][key])
            self.alpha, self.reward_mean, self.reward_std = checkpoint["extra"]["reward"]
        self.finish()
