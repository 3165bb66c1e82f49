"""IPL with an IQL actor: Inverse Preference Learning (Hejna & Sadigh, "Inverse Preference
Learning: Preference-based RL without a Reward Function", NeurIPS 2023), the IPL baseline of the
NOPE paper (Section V-A), trained on NOPE's preferences: every union segment is preferred over
every non-preferred segment (``safeneg_bench.agents.preference``).

Per update, in the order of the authors' IPL-IQL (jhejna/inverse-preference-learning,
research/algs/ipl_iql.py), over one batch made of the two sides of B preference pairs of H steps
and a batch of unlabeled steps from D_U (the authors' "replay" data):

1. V by expectile regression (IQL, Kostrikov et al. 2022, eq. 5) with expectile tau on the
   minimum of the twin target critics at the data's (s, a).
2. The implicit reward through the inverse Bellman operator (IPL eq. 3/4, IQL form):
   r(s, a) = Q(s, a) - gamma (1 - terminal) V(s'), with V(s') clipped to
   +-1 / (c (1 - gamma)) (the authors' target clipping: the bound on Q that the chi-square
   regularizer implies). Each twin critic minimizes the Bradley-Terry loss on segment sums of
   r (IPL eq. 5, via NOPE eq. 1) plus the chi-square regularizer c * E[r^2] (IPL eq. 6/7 with
   the chi-square divergence), averaged over preference and unlabeled steps with weight
   ``replay_weight`` on the latter.
3. The actor by advantage-weighted regression (IQL eq. 7): maximize
   exp((Q_target_min(s, a) - V(s)) / beta) * log pi(a|s) with the weights clipped at
   ``clip_score``; beta = 1/3 is an inverse temperature of 3.
4. Polyak averaging of the target critics.

The actor is a diagonal Gaussian with tanh mean and state-independent log std in
[-5, 2], as in the authors' gym-locomotion configuration; act() returns its mean. Actions are
mapped to [-1, 1] by the action bounds before any network sees them.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from safeneg_bench.agents.critics import ValueNetwork, expectile_loss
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
    seed_part,
    stack_size,
)
from safeneg_bench.agents.preference import (
    PreferencePairs,
    bradley_terry_loss,
    masked_mean,
    polyak_update,
    sample_seed_pairs,
)
from safeneg_bench.agents.training import Trainer
from safeneg_bench.data.views import AgentData


@dataclass
class IPLConfig:
    # The authors' gym-locomotion hyperparameters (configs/gym_locomotion/ipl_iql.yaml).
    chi2_coeff: float = 0.5  # c, weight of the chi-square regularizer on r
    expectile: float = 0.7
    beta: float = 1 / 3  # AWR temperature: weights exp(advantage / beta)
    clip_score: float = 100.0  # upper clip of the AWR weights
    replay_weight: float = 0.5  # share of the unlabeled steps in the V, chi-square and actor losses
    target_clipping: bool = True  # clip V(s') to the chi-square bound on Q
    learning_rate: float = 3e-4
    tau: float = 0.005
    hidden: tuple[int, ...] = (256, 256)
    gamma: float = 0.99
    batch_size: int = 256  # unlabeled D_U steps per update
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    # NOPE's preferences (the authors use 8 pairs of 64-step human-labelled segments).
    horizon: int = 10
    preference_batch_size: int = 16


class TwinQ(nn.Module):
    """Two critics Q_1, Q_2 on (normalized obs, action); forward -> [2, (K,) N]. The networks
    below are stacked, one per seed, with ``generators`` (inputs [K, N, ...])."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], generators=None):
        super().__init__()
        self.normalizer = Normalizer(obs_dim, stack_size(generators))
        self.nets = nn.ModuleList([mlp(obs_dim + act_dim, 1, hidden, generators=generators) for _ in range(2)])

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.normalizer(obs), action], dim=-1)
        return torch.stack([net(x).squeeze(-1) for net in self.nets])


class GaussianActor(nn.Module):
    """N(tanh(mlp(obs)), exp(log_std)^2), log std a free parameter per action dimension."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        log_std_min: float,
        log_std_max: float,
        generators=None,
    ):
        super().__init__()
        self.normalizer = Normalizer(obs_dim, stack_size(generators))
        self.net = mlp(obs_dim, act_dim, hidden, output_activation=nn.Tanh, generators=generators)
        self.stacked = generators is not None
        self.log_std = nn.Parameter(torch.zeros(len(generators), 1, act_dim) if self.stacked else torch.zeros(act_dim))
        self.log_std_bounds = (log_std_min, log_std_max)

    def forward(self, obs: torch.Tensor) -> torch.distributions.Normal:
        log_std = seed_part(self.log_std) if self.stacked else self.log_std
        std = log_std.clamp(*self.log_std_bounds).exp()
        return torch.distributions.Normal(self.net(self.normalizer(obs)), std)


class IPL(Trainer):
    name = "ipl"
    citation = (
        "Hejna and Sadigh, Inverse Preference Learning: Preference-based RL without a Reward Function,"
        " NeurIPS 2023 (IQL actor: Kostrikov, Nair and Levine, ICLR 2022)"
    )
    config_class = IPLConfig
    updates_per_profile = {"smoke": 200, "quick": 20_000, "paper": 1_000_000}  # authors: total_steps 1e6

    def __init__(self, config: IPLConfig | None = None):
        self.config = config or IPLConfig()
        self.actor: GaussianActor | None = None
        self.q: TwinQ | None = None
        self.value: ValueNetwork | None = None
        self.device = torch.device("cpu")

    def _build(self, dims: dict, generators: list[torch.Generator] | None = None) -> None:
        """The networks for ``dims`` (dimensions and action bounds), stacked with ``generators``."""
        cfg = self.config
        hidden, obs_dim, act_dim = tuple(cfg.hidden), dims["obs_dim"], dims["act_dim"]
        low, high = (np.asarray(dims[key], np.float32) for key in ("low", "high"))
        self.actor = GaussianActor(obs_dim, act_dim, hidden, cfg.log_std_min, cfg.log_std_max, generators)
        self.q = TwinQ(obs_dim, act_dim, hidden, generators)
        self.value = ValueNetwork(obs_dim, hidden, generators)
        self.bounds = ActionBounds(low, high)
        self._dims = dict(obs_dim=obs_dim, act_dim=act_dim, low=low.tolist(), high=high.tolist())

    def _modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "q": self.q, "value": self.value}

    def _to(self, device: torch.device) -> None:
        self.device = device
        for module in self._modules().values():
            module.to(device)
        self.bounds.to(device)

    # Training ------------------------------------------------------------------------------

    training_state = ("_data", "_optimizers", "_union", "q_target")

    def prepare(self, data: list[AgentData], updates: int) -> None:
        """Stacked networks (one per seed), their optimizers and samplers."""
        cfg = self.config
        self._data = data
        space, union = data[0].action_space, data[0].union
        dims = dict(obs_dim=union.observations.shape[1], act_dim=union.actions.shape[1], low=space.low, high=space.high)
        self._build(dims, seed_generators(self.seeds))
        all_obs = [np.concatenate([d.union.observations, d.non_preferred.observations]) for d in data]
        for module in self._modules().values():
            module.normalizer.fit(*all_obs)
        self._to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self._optimizers = {
            key: torch.optim.Adam(module.parameters(), lr=cfg.learning_rate) for key, module in self._modules().items()
        }
        self._union = SeedSteps(
            [d.union for d in data], self.device, ("observations", "actions", "next_observations", "terminals")
        )

    def _batch(self) -> tuple[PreferencePairs, dict[str, torch.Tensor]]:
        """Each seed's preference pairs and steps [pair side 1 | pair side 2 | unlabeled], [K, N, ...]."""
        cfg = self.config
        pairs = sample_seed_pairs(self._data, self.rngs, cfg.preference_batch_size, cfg.horizon, self.device)
        rows = self._union.sample(self.rngs, cfg.batch_size)
        steps = {
            key: torch.cat([pairs.flat(key), self._union[key][rows]], dim=1)
            for key in ("observations", "actions", "next_observations", "terminals")
        }
        steps["actions"] = self.bounds.to_unit(steps["actions"])
        return pairs, steps

    def _weighted_mean(self, values: torch.Tensor, pairs: PreferencePairs) -> torch.Tensor:
        """(1 - w) * mean over the valid preference steps + w * mean over the unlabeled steps,
        w = replay_weight (the authors' balancing of the two sources); values [..., K, N] -> [K]."""
        n_pref = 2 * pairs.preferred.batch_size * pairs.preferred.horizon
        mask, replay = pairs.flat("mask"), values[..., n_pref:]
        w = self.config.replay_weight
        return (1 - w) * masked_mean(values[..., :n_pref], mask) + w * masked_mean(
            replay, replay.new_ones(mask.shape[0], replay.shape[-1])
        )

    def _value_loss(self, pairs: PreferencePairs, steps: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """1. V: expectile regression on min_i Q_target_i(s, a). One seed's loss [1] and that
        target [1, N]."""
        with torch.no_grad():
            target_q = self.q_target(steps["observations"], steps["actions"]).min(0).values
        diff = target_q - self.value(steps["observations"])
        return self._weighted_mean(expectile_loss(diff, self.config.expectile), pairs), target_q

    def _q_loss(self, pairs: PreferencePairs, steps: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """2. Q: Bradley-Terry on r = Q - gamma V(s'), plus the chi-square regularizer. One seed's
        loss and the std of its implied reward, [1] each."""
        cfg = self.config
        discount = cfg.gamma * (1 - steps["terminals"])  # a terminal state is absorbing, value 0
        with torch.no_grad():
            next_v = self.value(steps["next_observations"])
            if cfg.target_clipping:
                limit = 1.0 / (cfg.chi2_coeff * (1 - discount))
                next_v = torch.maximum(torch.minimum(next_v, limit), -limit)
        reward = self.q(steps["observations"], steps["actions"]) - discount * next_v  # [2, 1, N]
        n_pref = 2 * pairs.preferred.batch_size * pairs.preferred.horizon
        preferred_r, non_preferred_r = pairs.split(reward[..., :n_pref])
        preference = bradley_terry_loss(preferred_r, non_preferred_r, pairs.preferred.mask, pairs.non_preferred.mask)
        loss = preference.mean(0) + cfg.chi2_coeff * self._weighted_mean(reward**2, pairs)
        return loss, reward.detach().transpose(0, 1).flatten(1).std(-1)

    def _actor_loss(self, pairs: PreferencePairs, steps: dict, target_q: torch.Tensor) -> torch.Tensor:
        """3. Actor: advantage-weighted regression with clipped weights; one seed's loss, [1]."""
        cfg = self.config
        obs = steps["observations"]
        with torch.no_grad():
            weights = torch.exp((target_q - self.value(obs)) / cfg.beta).clamp(max=cfg.clip_score)
        log_prob = self.actor(obs).log_prob(steps["actions"]).sum(-1)
        return self._weighted_mean(-weights * log_prob, pairs)

    def update(self, step: int) -> dict[str, torch.Tensor]:
        """Items 1-4 for every seed of the stack."""
        pairs, steps = self._batch()
        value_loss, target_q = per_seed(self._value_loss, pairs, steps)
        self._step("value", value_loss)
        q_loss, reward_std = per_seed(self._q_loss, pairs, steps)
        self._step("q", q_loss)
        self._step("actor", per_seed(self._actor_loss, pairs, steps, target_q))
        polyak_update(self.q_target, self.q, self.config.tau)  # 4. Target critics.
        return {"value_loss": value_loss.detach(), "q_loss": q_loss.detach(), "implied_reward_std": reward_std}

    def _step(self, key: str, loss: torch.Tensor) -> None:
        """One optimizer step on the per-seed losses [K] (the seeds share no parameter)."""
        optimizer = self._optimizers[key]
        optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimizer.step()

    def seed_agent(self, k: int) -> IPL:
        agent = IPL(self.config)
        agent._build(self._dims)
        for key, module in agent._modules().items():
            load_seed(module, self._modules()[key], k)
        agent._to(self.device)
        agent.finish()
        return agent

    # Acting and inspection -----------------------------------------------------------------

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.tensor(np.asarray(array, dtype=np.float32), device=self.device)  # copy: may be read-only

    @torch.no_grad()
    def act(self, observations: np.ndarray) -> np.ndarray:
        mean = self.actor(self._tensor(observations)).mean
        return self.bounds.from_unit(mean).cpu().numpy().astype(np.float32)

    @torch.no_grad()
    def q_values(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """min_i Q_i(s, a), [N]: for diagnostics."""
        actions = self.bounds.to_unit(self._tensor(actions))
        return self.q(self._tensor(observations), actions).min(0).values.cpu().numpy()

    @torch.no_grad()
    def rewards(
        self, observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray, terminals: np.ndarray
    ) -> np.ndarray:
        """The implicit reward Q(s, a) - gamma (1 - terminal) V(s') (mean over the twin critics),
        [N]: for diagnostics and tests."""
        cfg = self.config
        actions = self.bounds.to_unit(self._tensor(actions))
        discount = cfg.gamma * (1 - self._tensor(terminals))
        q = self.q(self._tensor(observations), actions).mean(0)
        return (q - discount * self.value(self._tensor(next_observations))).cpu().numpy()

    def save(self, path) -> None:
        save_checkpoint(path, self.config, self._modules(), **self._dims)

    def load(self, path) -> None:
        checkpoint = load_checkpoint(path)
        self.config = config_from(IPLConfig, checkpoint["config"])
        self._build(checkpoint["extra"])
        for key, module in self._modules().items():
            module.load_state_dict(checkpoint["modules"][key])
        self._to(torch.device("cpu"))
        self.finish()
