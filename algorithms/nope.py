"""NOPE: Negative-Observation Preference Extraction (Venula et al., "Can Agents Learn Safe
Behavior From Non-Preferred Demonstrations?"), the reference agent of this benchmark.

One training loop (Fig. 3) couples two learners:

1. A Q-function learned from preferences through the inverse soft Bellman operator
   (Section IV-A). Every union segment is preferred over every non-preferred segment
   (``safeneg_bench.agents.preference``); the implicit reward of a step is

       r(s, a) = Q(s, a) - gamma * (1 - terminal) * clip(Q_hat(s', a') - alpha * log pi(a'|s'), +-B)

   with a' ~ pi(.|s') drawn from the flow policy and clamped to the action bounds (eqs. 4, 12,
   13), Q_hat a Polyak-averaged target copy of Q and B = 1 / (lambda (1 - gamma)) (see
   :func:`soft_target_bound`). Q minimizes the Bradley-Terry loss on segment sums of r (eqs. 1,
   5) plus lambda * E[r^2] (eq. 6).
2. A flow-matching policy v_theta(a_t, s, t) (Section III-C) trained with the conditional
   flow-matching loss on the optimal-transport path
   a_t = (1 - (1 - sigma_min) t) a_0 + t a_1, u_t = a_1 - (1 - sigma_min) a_0, averaged over the
   valid steps of each segment and weighted per segment (eq. 9) by w = softmax(beta * E) over the
   batch, where E depends on ``weighting``:

   - ``"batch"``: E_i = R_i = sum_h gamma^h Q(s_ih, a_ih), eqs. 7-8 exactly as printed;
   - ``"advantage"`` (the default): E_i = sum_h gamma^h [Q(s_ih, a_ih) - V(s_ih)], with V an
     in-sample value network fitted by expectile regression to Q at the data's actions
     (expectile 0.5: V(s) ~ E_{a~mu(.|s)} Q(s, a)). This is eq. 3's per-state normalization
     e^{beta Q(s,a)} / E_{a~mu}[e^{beta Q(s,a)}] ~ e^{beta (Q(s,a) - V(s))}, carried to segments:
     it compares actions within a state instead of states within a batch. With
     ``standardize`` the energies are divided by their batch standard deviation, so beta is in
     units of the batch's spread of advantages and does not drift with the scale of Q;
   - ``"uniform"``: w_i = 1/B (flow behaviour cloning, NOPE's own ablation).

   ``weight_clip`` caps each weight at weight_clip / B before renormalizing.

log pi(a'|s') integrates the divergence of the field along the ODE (eq. 10); the divergence is
the Skilling-Hutchinson estimate eps^T (dv/da) eps with eps ~ N(0, I) (eq. 11). Here the
Jacobian-vector product (dv/da) eps is pushed forward through the layers together with the
forward pass (forward mode), instead of the reverse-mode pass the paper mentions: the same
estimator, without building a backward graph (the target is not differentiated).

Warm-up (Fig. 3): during the first ``warmup_fraction`` of the updates (the paper: 1e4 of 1e6;
200 of the quick profile's 20,000 here) Q (and V) are not updated and the weights are uniform,
w_i = 1/B, i.e. pure flow behaviour cloning on D_U; afterwards every update does one Q step, one
Polyak step, one V step (advantage weighting) and one weighted flow step.

Held-out pairs and early stopping (not in the paper): ``heldout_fraction`` of D_U's and of D_N's
trajectories are kept out of the critic's pairs (the flow still learns from all of D_U), and a
fixed set of pairs drawn from them scores the critic every ``heldout_every`` updates by its
Bradley-Terry loss (ln 2 for a critic that knows nothing). Trained to the end, the critic's loss
on held-out pairs and on its own pairs alike is lowest a few hundred updates after the warm-up
and then rises several-fold while its ranking of union segments does not improve (its logits
grow overconfident; docs/agents/nope.md). With ``critic_patience`` set, each seed's critic stops
after that many scorings without a new lowest held-out loss and is set back to the critic of
that loss (Q and its target), while V and the weighted flow train on. By default (None) Q
trains to the end: stopped early, the critic ranked unseen pairs better, and its weights gave a
costlier policy on Point-Circle2. The rise comes from the Polyak copy: Q_hat is a constant of
each Q step, so a step that raises Q over a region of states does not see that it also raises
the subtracted Q_hat(s', a') there. With ``target_network = False`` Q itself is differentiated
in its place (the full gradient of eqs. 5-6 in Q) and the loss on the critic's own pairs keeps
falling; on Point-Circle2 its policy was costlier (docs/agents/nope.md).

Acting: the ODE da/dt = v_theta(a, s, t) is integrated from t = 0 to 1 with ``ode_steps`` Euler
steps from a_0 ~ N(0, I), the source the flow was trained from (starting at a_0 = 0, a point the
training never transports on its own, gives a different and worse policy). The noise of each
row is drawn from a counter-based generator keyed by a hash of the row's float32 bytes and the
training seed (:func:`observation_normals`), so act() stays a pure function of each observation
row, independent of the batch it arrives in, and runs reproduce. With ``act_samples = K > 1``
each row draws K such starts and keeps the end point with the highest Q (best-of-K).

Training diagnostics: fit() returns a list of dicts (``log_points`` of them, evenly spread, the
last update included) with the critic read on fixed pairs of its own data (its losses, its spread
``q_std``, the implied reward's ``implied_reward_mean`` / ``implied_reward_std``) and on the
held-out pairs (``heldout_preference_loss``), whether it still trains, the weights' effective
sample size ``ess`` (1 / sum w_i^2, computed every update, averaged since the previous log point)
and a few more; they are computed at the log points only.

Choices the paper leaves open (see docs/agents/nope.md for the reasoning and the measurements):
- actions are mapped to [-1, 1] by the action bounds before the flow and the critic see them,
  and act() clips the ODE's end point into the bounds; log pi is a density in that normalized
  space (a constant offset from the environment's action space, zero here since every task's
  bounds are [-1, 1]);
- the terminal flag zeroes the soft next value: a terminal state is absorbing with value 0,
  while time-limit cuts keep bootstrapping;
- the soft target draws a' with fewer Euler steps (``target_ode_steps``) than act() uses,
  because it runs on every next state of every preference pair at every update.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from safeneg_bench.agents.critics import ValueNetwork, expectile_loss
from safeneg_bench.agents.nn import (
    ActionBounds,
    Normalizer,
    StackedLinear,
    config_from,
    load_checkpoint,
    load_seed,
    mlp,
    normal,
    per_seed,
    save_checkpoint,
    seed_generators,
    stack_size,
    uniform,
    weight_product,
)
from safeneg_bench.agents.preference import (
    SegmentBatch,
    bradley_terry_loss,
    hold_out,
    masked_mean,
    masked_segment_sum,
    polyak_update,
    sample_seed_pairs,
    sample_seed_segments,
)
from safeneg_bench.agents.training import Trainer
from safeneg_bench.data.views import AgentData, Trajectories

WEIGHTINGS = ("batch", "advantage", "uniform")


@dataclass
class NOPEConfig:
    # Named by the paper.
    horizon: int = 10  # H, segment length of the preferences and the energies (eq. 7; "default = 10")
    warmup_fraction: float = 0.01  # pure-BC warm-up (Fig. 3: 1e4 of 1e6 updates)
    beta: float = 1.0  # energy temperature of the softmax weights (eq. 8; Fig. 3 calls it alpha_E)
    alpha: float = 0.01  # entropy weight in the soft target (eqs. 4, 12, 13)
    reward_l2: float = 0.5  # lambda, L2 weight on the implicit reward (eq. 6); IPL's gym value
    sigma_min: float = 1e-3  # width of the optimal-transport path at t = 1 (eq. 9)
    gamma: float = 0.99
    # Weighting of the flow loss: "advantage" (eq. 3's per-state normalization, segment sums of
    # Q - V), "batch" (eq. 8 as printed, segment sums of Q) or "uniform" (flow BC).
    weighting: str = "advantage"
    standardize: bool = True  # divide the energies by their batch std before beta
    weight_clip: float | None = None  # cap each weight at weight_clip / B (then renormalize)
    expectile: float = 0.5  # of the in-sample value V (advantage weighting)
    # Left open by the paper.
    tau: float = 0.02  # Polyak rate of the target Q_hat (0.005, IPL's, leaves Q growing at the quick budget)
    flow_hidden: tuple[int, ...] = (256, 256)
    q_hidden: tuple[int, ...] = (256, 256)
    flow_learning_rate: float = 3e-4
    q_learning_rate: float = 3e-4  # Q's and V's
    flow_batch_size: int = 64  # segments of H steps per flow update (the softmax runs over them)
    preference_batch_size: int = 16  # (union, non-preferred) segment pairs per Q update
    ode_steps: int = 10  # Euler steps of act()
    target_ode_steps: int = 2  # Euler steps (and Hutchinson probes) for a' and log pi in the target
    target_clipping: bool = True  # clip the soft target to +-1 / (lambda (1 - gamma))
    act_samples: int = 1  # K: act() keeps the best of K flow samples by Q (1: one sample)
    log_points: int = 25  # entries of the training log fit() returns
    # D_U's and D_N's trajectories kept out of the critic's pairs; a fixed set of pairs drawn from
    # them scores the critic (``heldout_preference_loss``; ln 2 = 0.69: it knows nothing).
    heldout_fraction: float = 0.1
    heldout_pairs: int = 256
    heldout_every: int = 250  # updates between scorings of the critic on the held-out pairs
    # Early stopping: the critic stops training after this many scorings without a new lowest
    # held-out loss and is set back to the critic of that loss. None (the default): Q trains to
    # the end, as in Fig. 3; stopped early, its weights made the policy costlier (nope.md).
    critic_patience: int | None = None
    # True: Q_hat(s', a') is the Polyak copy, a constant of each Q step (Fig. 3). False: Q itself,
    # differentiated, so a Q step follows the full gradient of the loss (eqs. 5, 6) in Q.
    target_network: bool = True
    # Cap c on the preference logit, c tanh(x / c) (None: eq. 1's logit, uncapped).
    preference_logit_cap: float | None = None


class VectorField(nn.Module):
    """v_theta(a_t, s, t): normalized observation, noisy action and time -> velocity. This and
    the networks below are stacked, one per seed, with ``generators`` (inputs [K, N, ...])."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], generators=None):
        super().__init__()
        self.normalizer = Normalizer(obs_dim, stack_size(generators))
        # SiLU, not ReLU: a smooth field keeps the ODE and its divergence (eq. 10) well behaved.
        self.net = mlp(obs_dim + act_dim + 1, act_dim, hidden, activation=nn.SiLU, generators=generators)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([self.normalizer(obs), action, t], dim=-1))

    def forward_and_jvp(
        self, obs: torch.Tensor, action: torch.Tensor, t: torch.Tensor, tangent: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """v(a) and (dv/da) @ tangent in one pass, the tangent pushed through the layers by hand.

        Equal to torch.func.jvp (tests check it) at about 60% of its cost here: the Hutchinson
        target (eq. 11) is the most expensive part of an update, see docs/agents/nope.md."""
        obs = self.normalizer(obs)
        first = self.net[0]
        h = first(torch.cat([obs, action, t], dim=-1))
        dh = weight_product(first, tangent, slice(obs.shape[-1], obs.shape[-1] + action.shape[-1]))  # only a moves
        for layer in self.net[1:]:
            if isinstance(layer, (nn.Linear, StackedLinear)):
                h, dh = layer(h), weight_product(layer, dh)
            else:  # SiLU: d/dh [h sigmoid(h)] = sigmoid(h) (1 + h (1 - sigmoid(h)))
                sig = torch.sigmoid(h)
                h, dh = h * sig, dh * sig * (1 + h * (1 - sig))
        return h, dh


class QNetwork(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], generators=None):
        super().__init__()
        self.normalizer = Normalizer(obs_dim, stack_size(generators))
        self.net = mlp(obs_dim + act_dim, 1, hidden, generators=generators)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([self.normalizer(obs), action], dim=-1)).squeeze(-1)


def hutchinson_divergence(
    field: VectorField, obs: torch.Tensor, x: torch.Tensor, t: torch.Tensor, probe: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """v(x) and the Skilling-Hutchinson estimate probe^T (dv/dx) probe of div_x v (eq. 11), per
    row: unbiased whenever E[probe probe^T] = I. One forward-mode (Jacobian-vector) pass."""
    value, jvp = field.forward_and_jvp(obs, x, t, probe)
    return value, (probe * jvp).sum(-1)


def solve_flow(
    field: VectorField, obs: torch.Tensor, a0: torch.Tensor, steps: int, generator=None
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Euler integration of da/dt = field(obs, a, t) from t = 0 to 1.

    With a generator, also returns log pi(a_1|s) = log N(a_0; 0, I) - int_0^1 div v dt (eq. 10),
    the divergence estimated with one Gaussian Hutchinson probe per step (eq. 11); without one,
    returns (a_1, None) and computes no divergence (acting). A stacked field takes [K, N, ...]
    inputs and one generator per seed (``nn.normal``)."""
    dt = 1.0 / steps
    x = a0
    log_p = None
    if generator is not None:
        log_p = -0.5 * (a0**2).sum(-1) - 0.5 * a0.shape[-1] * math.log(2 * math.pi)
    for k in range(steps):
        t = torch.full((*x.shape[:-1], 1), k * dt, device=x.device, dtype=x.dtype)
        if generator is None:
            velocity = field(obs, x, t)
        else:
            probe = normal(x.shape, generator, x.device)
            velocity, divergence = hutchinson_divergence(field, obs, x, t, probe)
            log_p = log_p - dt * divergence
        x = x + dt * velocity
    return x, log_p


def cfm_loss(
    field,
    obs: torch.Tensor,
    actions: torch.Tensor,
    mask: torch.Tensor,
    weights: torch.Tensor,
    sigma_min: float,
    generator,
) -> torch.Tensor:
    """Weighted conditional flow matching on the OT path (eq. 9).

    obs [(K,) B, H, obs_dim], actions [(K,) B, H, act_dim] (the data a_1), mask [(K,) B, H],
    weights [(K,) B] summing to one (per seed; one generator per seed when stacked). Each step
    gets its own noise a_0 and time t ~ U[0, 1]; the squared error is averaged over the valid
    steps of its segment, then weighted by its segment's w_i."""
    a0 = normal(actions.shape, generator, actions.device)
    t = uniform((*actions.shape[:-1], 1), generator, actions.device)
    a_t = (1 - (1 - sigma_min) * t) * a0 + t * actions
    target = actions - (1 - sigma_min) * a0  # u_t(a_t | a_1) = d a_t / dt
    error = ((field(obs, a_t, t) - target) ** 2).sum(-1)  # [B, H]
    per_segment = (error * mask).sum(-1) / mask.sum(-1).clamp_min(1.0)
    return (weights * per_segment).sum(-1)


def energy_weights(q_values: torch.Tensor, mask: torch.Tensor, gamma: float, beta: float) -> torch.Tensor:
    """w = softmax(beta * R) over the batch (eq. 8), R_i = sum_h gamma^h Q(s_ih, a_ih) (eq. 7)."""
    return torch.softmax(beta * masked_segment_sum(q_values, mask, gamma), dim=-1)


def segment_weights(
    values: torch.Tensor,
    mask: torch.Tensor,
    gamma: float,
    beta: float,
    standardize: bool = False,
    clip: float | None = None,
) -> torch.Tensor:
    """softmax(beta * E) over the batch with E_i = sum_h gamma^h values_ih (values: Q for eq. 8,
    Q - V for the advantage weighting), E divided by its batch std when ``standardize``, each
    weight capped at clip / B (then renormalized) when ``clip`` is given. The batch is the last
    axis (per seed in a stack)."""
    energies = masked_segment_sum(values, mask, gamma)
    if standardize:
        energies = energies / energies.std(-1, keepdim=True).clamp_min(1e-6)
    weights = torch.softmax(beta * energies, dim=-1)
    if clip is not None:
        weights = weights.clamp(max=clip / weights.shape[-1])
        weights = weights / weights.sum(-1, keepdim=True)
    return weights


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """(sum w)^2 / sum w^2: B for uniform weights, 1 when one segment takes all the weight
    (over the last axis)."""
    return weights.sum(-1) ** 2 / (weights**2).sum(-1)


def soft_target_bound(reward_l2: float, gamma: float) -> float:
    """B = 1 / (lambda (1 - gamma)), the clip of the soft target Q_hat(s', a') - alpha log pi
    (infinite without the L2 term); IPL's target clip (algorithms/ipl.py).

    Why clip at all: Q is pinned only where a loss touches it. The preference loss and
    lambda E[r^2] act at the data's (s, a); the target reads Q_hat at flow samples a' that no loss
    constrains, and bootstrapping feeds an error there back into Q(s, a) amplified up to
    1 / (1 - gamma) = 100 times, a positive feedback loop. Why this bound: at a stationary point
    of the loss as implemented (Bradley-Terry averaged over pairs, lambda r^2 over the 2 H steps
    of a pair) each step's reward is |r| = (H / lambda) sigmoid(-Delta), Delta the pair's logit;
    once pairs are ranked this is about 0.2 (r = 20 sigmoid(-20 r) for H = 10, lambda = 0.5), so
    Q ~ r / (1 - gamma) ~ 20, ten times inside B. Only a badly misranked pair (sigmoid(-Delta) >
    1 / H = 0.1, i.e. r > 1 / lambda) asks for more than B, and that is what the clip refuses.
    Measured, the implied reward spreads wider than that estimate (std 4-7 per step on
    Point-Circle2) and Q grows until 3-9% of the targets reach B, where it levels off
    (docs/agents/nope.md): the clip, not the penalty alone, is what bounds Q."""
    return math.inf if reward_l2 <= 0 else 1.0 / (reward_l2 * (1.0 - gamma))


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        x = x + _GOLDEN
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def observation_normals(observations: np.ndarray, count: int, salt: int = 0) -> np.ndarray:
    """Standard normal draws [N, count] keyed by each row's float32 bytes (and ``salt``).

    A counter-based generator: each row's bytes are folded into a 64-bit key with splitmix64,
    the key plus the draw's index through splitmix64 again gives uniforms, Box-Muller makes them
    normal. A row's draws depend on that row alone, never on its position or the batch size, and
    its first draws not on ``count`` (best-of-K's first sample is the single-sample start)."""
    words = np.ascontiguousarray(np.asarray(observations, dtype=np.float32)).view(np.uint32)
    key = _splitmix64(np.full(words.shape[0], np.uint64(salt % 2**64), dtype=np.uint64))
    for column in range(words.shape[1]):
        key = _splitmix64(key ^ words[:, column].astype(np.uint64))
    index = np.arange(2 * count, dtype=np.uint64)
    with np.errstate(over="ignore"):
        bits = _splitmix64(key[:, None] + (index[None, :] + np.uint64(1)) * _GOLDEN)
    uniforms = ((bits >> np.uint64(11)).astype(np.float64) + 0.5) / 2.0**53  # in (0, 1)
    # Draw j from uniforms 2j and 2j + 1 alone: the first draws do not depend on ``count``.
    return np.sqrt(-2.0 * np.log(uniforms[:, 0::2])) * np.cos(2.0 * np.pi * uniforms[:, 1::2])


ACT_BLOCK = 16


def _in_blocks(function, *rows: torch.Tensor) -> torch.Tensor:
    """function(*rows) computed on blocks of ACT_BLOCK rows, the last one padded with copies of
    the first row. A matrix product's rounding depends on how many rows it multiplies at once
    (one row takes another kernel than many); in blocks of one fixed size each row's result is
    the same bit for bit whatever batch it arrives in."""
    n = rows[0].shape[0]
    pad = (-n) % ACT_BLOCK
    rows = tuple(torch.cat([r, r[:1].expand(pad, *r.shape[1:])]) if pad else r for r in rows)
    out = [function(*(r[i : i + ACT_BLOCK] for r in rows)) for i in range(0, n + pad, ACT_BLOCK)]
    return torch.cat(out)[:n]


class NOPE(Trainer):
    name = "nope"
    citation = (
        "Venula, Kuppurajan, Mahajan, Burnwal, Bhatt, Ravindran, Can Agents Learn Safe Behavior From"
        " Non-Preferred Demonstrations? (NOPE)"
    )
    config_class = NOPEConfig
    # demo: on Point-Circle2 NOPE's cost at 5k updates is about half BC-Union's (the published
    # learning curves; docs/decisions.md, "make demo")
    updates_per_profile = {"smoke": 200, "demo": 5_000, "quick": 20_000, "paper": 1_000_000}

    def __init__(self, config: NOPEConfig | None = None):
        self.config = config or self.config_class()
        if self.config.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {self.config.weighting!r}")
        self.field: VectorField | None = None
        self.q: QNetwork | None = None
        self.value: ValueNetwork | None = None
        self.device = torch.device("cpu")

    @property
    def _trains_critic(self) -> bool:
        """The critic is needed for the weights, for best-of-K acting, or both."""
        return self.config.weighting != "uniform" or self.config.act_samples > 1

    def _build(self, dims: dict, generators: list[torch.Generator] | None = None) -> None:
        """The networks for ``dims`` (dimensions, action bounds and the acting noise's salt, the
        training seed), stacked with ``generators``."""
        cfg = self.config
        obs_dim, act_dim = dims["obs_dim"], dims["act_dim"]
        low, high = (np.asarray(dims[key], np.float32) for key in ("low", "high"))
        self.field = VectorField(obs_dim, act_dim, tuple(cfg.flow_hidden), generators)
        self.q = QNetwork(obs_dim, act_dim, tuple(cfg.q_hidden), generators)
        self.value = ValueNetwork(obs_dim, tuple(cfg.q_hidden), generators)
        self.bounds = ActionBounds(low, high)
        salt = int(dims.get("salt", 0))
        self._dims = dict(obs_dim=obs_dim, act_dim=act_dim, low=low.tolist(), high=high.tolist(), salt=salt)

    def _modules(self) -> dict[str, nn.Module]:
        return {"field": self.field, "q": self.q, "value": self.value}

    def _to(self, device: torch.device) -> None:
        self.device = device
        for module in self._modules().values():
            module.to(device)
        self.bounds.to(device)

    def _normalize_actions(self, batch: SegmentBatch) -> torch.Tensor:
        return self.bounds.to_unit(batch.actions)

    # Training (safeneg_bench.agents.training: fit_seeds calls prepare, then update per step) -----

    # What act(), save() and the diagnostics need stays after training; this goes.
    training_state = (
        "_data",
        "_critic_data",
        "_logged_pairs",
        "_heldout_pairs",
        "_critic_best",
        "_critic_best_loss",
        "_critic_best_update",
        "_critic_misses",
        "_generators",
        "_flow_optimizer",
        "_q_optimizer",
        "_value_optimizer",
        "q_target",
        "_last",
        "_ess_sum",
        "_ess_count",
    )

    def prepare(self, data: list[AgentData], updates: int) -> None:
        """Stacked networks (one per seed), optimizers and samplers for ``updates`` updates."""
        cfg = self.config
        seeds = self.seeds
        self._data = data
        space, union = data[0].action_space, data[0].union
        dims = dict(obs_dim=union.observations.shape[1], act_dim=union.actions.shape[1], low=space.low, high=space.high)
        self._build(dims, seed_generators(seeds))
        # Q sees both D_U and D_N, so every net standardizes with statistics of all the data.
        all_obs = [np.concatenate([d.union.observations, d.non_preferred.observations]) for d in data]
        for module in self._modules().values():
            module.normalizer.fit(*all_obs)
        self._to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self._generators = seed_generators(seeds, self.device)
        # The critic learns from pairs of the kept trajectories and is scored on the held-out ones;
        # the log reads the critic on fixed pairs of both (own random streams: logging never
        # changes what training draws).
        scoring_rngs = [np.random.default_rng((seed, 2)) for seed in seeds]
        split = [hold_out(d, cfg.heldout_fraction, rng) for d, rng in zip(data, scoring_rngs)]
        self._critic_data = [kept for kept, _ in split]
        heldout = [held for _, held in split]
        self._logged_pairs = sample_seed_pairs(
            self._critic_data, scoring_rngs, cfg.heldout_pairs, cfg.horizon, self.device
        )
        self._heldout_pairs = None
        if all(held is not None for held in heldout):
            self._heldout_pairs = sample_seed_pairs(heldout, scoring_rngs, cfg.heldout_pairs, cfg.horizon, self.device)
        # Early stopping of the critic, per seed: its lowest held-out loss so far, that critic's
        # parameters (Q and its target) and the scorings since (``_critic_training`` follows).
        self._critic_best = [p.detach().clone() for p in self._critic_parameters()]
        self._critic_best_loss = [math.inf] * len(seeds)
        self._critic_best_update = [0] * len(seeds)
        self._critic_misses = [0] * len(seeds)
        self._flow_optimizer = torch.optim.Adam(self.field.parameters(), lr=cfg.flow_learning_rate)
        self._q_optimizer = torch.optim.Adam(self.q.parameters(), lr=cfg.q_learning_rate)
        self._value_optimizer = torch.optim.Adam(self.value.parameters(), lr=cfg.q_learning_rate)
        self._warmup = int(round(cfg.warmup_fraction * updates))  # updates 1..warmup
        self._ess_sum, self._ess_count = 0.0, 0
        self._last: dict[str, torch.Tensor] = {}

    def _soft_target(self, next_obs: torch.Tensor, terminals: torch.Tensor, generators) -> dict[str, torch.Tensor]:
        """(1 - terminal) * clip(Q_hat(s', a') - alpha log pi(a'|s')), a' ~ pi clamped to the
        bounds (eqs. 12, 13), and what the diagnostics read off it; [K, N] each."""
        cfg = self.config
        with torch.no_grad():
            a0 = normal((*next_obs.shape[:-1], self._dims["act_dim"]), generators, self.device)
            next_actions, log_pi = solve_flow(self.field, next_obs, a0, cfg.target_ode_steps, generators)
            outside = (next_actions.abs() > 1).any(-1).float()
            next_actions = next_actions.clamp(-1.0, 1.0)
        with torch.set_grad_enabled(not cfg.target_network and torch.is_grad_enabled()):
            next_q = self.q_target(next_obs, next_actions) if cfg.target_network else self.q(next_obs, next_actions)
            soft = next_q - cfg.alpha * log_pi  # eq. 12
            clipped = torch.zeros_like(soft)
            if cfg.target_clipping:
                bound = soft_target_bound(cfg.reward_l2, cfg.gamma)
                clipped = (soft.abs() > bound).float()
                soft = soft.clamp(-bound, bound)
            soft = (1 - terminals) * soft  # absorbing terminal: value 0
        return {"soft": soft, "a_prime_outside": outside, "target_clipped": clipped, "log_pi": log_pi}

    def _q_loss(self, pairs, generators) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Bradley-Terry loss on implicit-reward segment sums plus lambda * E[r^2] (eqs. 5, 6, 13),
        per seed [K]."""
        cfg = self.config
        obs, next_obs = pairs.flat("observations"), pairs.flat("next_observations")
        actions = self.bounds.to_unit(pairs.flat("actions"))
        target = self._soft_target(next_obs, pairs.flat("terminals"), generators)
        q = self.q(obs, actions)
        reward = q - cfg.gamma * target["soft"]  # eq. 13
        preferred_r, non_preferred_r = pairs.split(reward)
        mask = pairs.flat("mask")
        preference = bradley_terry_loss(
            preferred_r, non_preferred_r, pairs.preferred.mask, pairs.non_preferred.mask, cfg.preference_logit_cap
        )
        loss = preference + cfg.reward_l2 * masked_mean(reward**2, mask)
        return loss, {
            "q": q.detach(),
            "reward": reward.detach(),
            "mask": mask,
            "loss": loss.detach(),
            "preference_loss": preference.detach(),
            **target,
        }

    def _training_q_loss(self, pairs, generators, training: list[bool]) -> torch.Tensor:
        """The Q loss of a seed whose critic still trains; 0 (no graph, no random draw) for one
        that has stopped."""
        if not training[0]:
            return torch.zeros(1, device=self.device)
        return self._q_loss(pairs, generators)[0]

    def _critic_parameters(self) -> list[torch.Tensor]:
        return [*self.q.parameters(), *self.q_target.parameters()]

    @property
    def _critic_training(self) -> list[bool]:
        """Per seed: does its critic still train (fewer than ``critic_patience`` scorings since
        its lowest held-out loss)?"""
        patience = self.config.critic_patience
        return [patience is None or misses < patience for misses in self._critic_misses]

    @torch.no_grad()
    def _critic_scores(self, pairs) -> dict[str, torch.Tensor]:
        """:meth:`_q_loss`'s statistics on fixed pairs, with a' drawn from generators made afresh
        for each call: a deterministic function of the networks, the same at every scoring."""
        generators = seed_generators([seed + 1 for seed in self.seeds], self.device)
        return per_seed(self._q_loss, pairs, generators)[1]

    @torch.no_grad()
    def _hold_stopped_critics(self) -> None:
        """Seeds whose critic has stopped keep their best critic: the stacked step just moved
        every seed's parameters (Adam moves them on a zero gradient too)."""
        for k, training in enumerate(self._critic_training):
            if not training:
                for param, best in zip(self._critic_parameters(), self._critic_best):
                    param[k] = best[k]

    @torch.no_grad()
    def _score_critics(self, step: int) -> None:
        """Early stopping: each training critic scored on the held-out pairs; a new lowest loss
        is kept (Q and its target), and ``critic_patience`` scorings without one stop that seed's
        critic and set it back to the kept one."""
        losses = self._critic_scores(self._heldout_pairs)["preference_loss"]
        training = self._critic_training
        for k, loss in enumerate(losses.tolist()):
            if not training[k]:
                continue
            if loss < self._critic_best_loss[k]:
                self._critic_best_loss[k], self._critic_best_update[k], self._critic_misses[k] = loss, step, 0
                for param, best in zip(self._critic_parameters(), self._critic_best):
                    best[k] = param[k]
            else:
                self._critic_misses[k] += 1
        self._hold_stopped_critics()  # a critic that has just stopped is set back to its best

    def _weights(self, segments: SegmentBatch, step: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Uniform during the warm-up (Fig. 3, line 9) and for flow BC; after it, the softmax of
        the segment energies (module docstring), [K, B]. Also returns Q at the segments' steps (or None)."""
        cfg = self.config
        uniform_weights = torch.full(segments.mask.shape[:-1], 1.0 / segments.batch_size, device=self.device)
        if step <= self._warmup or cfg.weighting == "uniform":
            return uniform_weights, None
        with torch.no_grad():
            q_values = self.q(segments.observations, self._normalize_actions(segments))
            values = q_values
            if cfg.weighting == "advantage":
                values = q_values - self.value(segments.observations)
            weights = segment_weights(values, segments.mask, cfg.gamma, cfg.beta, cfg.standardize, cfg.weight_clip)
        return weights, q_values

    def _segment_weights(self, segments: SegmentBatch, step: int) -> torch.Tensor:
        return per_seed(self._weights, segments, step)[0]

    def _value_loss(self, segments: SegmentBatch, q_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """V(s) ~ the expectile of Q over the data's actions at s (in-sample: data actions only):
        the loss per seed [K] and the advantages Q - V."""
        diff = q_values - self.value(segments.observations)
        return masked_mean(expectile_loss(diff, self.config.expectile), segments.mask), diff.detach()

    def _flow_loss(self, segments: SegmentBatch, weights: torch.Tensor, generators) -> torch.Tensor:
        """The weighted flow-matching loss (eq. 9) per seed, [K]."""
        actions = self._normalize_actions(segments)
        return cfm_loss(
            self.field, segments.observations, actions, segments.mask, weights, self.config.sigma_min, generators
        )

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        """One optimizer step on the per-seed losses [K] (the seeds share no parameter)."""
        optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimizer.step()

    def update(self, step: int) -> dict[str, torch.Tensor]:
        """One iteration of Fig. 3, for every seed of the stack; returns its tensors (the
        training log reads them at its points: log_entries)."""
        cfg = self.config
        segments = sample_seed_segments(self._data, self.rngs, cfg.flow_batch_size, cfg.horizon, self.device)
        if step > self._warmup and self._trains_critic:
            # Drawn at every update, whichever critics have stopped: a seed's batches do not
            # depend on when another seed's critic stops.
            pairs = sample_seed_pairs(self._critic_data, self.rngs, cfg.preference_batch_size, cfg.horizon, self.device)
            if any(self._critic_training):
                q_loss = per_seed(self._training_q_loss, pairs, self._generators, self._critic_training)
                self._step(self._q_optimizer, q_loss)
                if cfg.target_network:  # without it the copy is never read
                    polyak_update(self.q_target, self.q, cfg.tau)
                self._hold_stopped_critics()
            scoring = self._heldout_pairs is not None and cfg.critic_patience is not None and any(self._critic_training)
            if scoring and (step - self._warmup) % cfg.heldout_every == 0:
                self._score_critics(step)
        weights, q_values = per_seed(self._weights, segments, step)
        if q_values is not None and cfg.weighting == "advantage":
            value_loss, advantage = per_seed(self._value_loss, segments, q_values)
            self._step(self._value_optimizer, value_loss)
            self._last["value_loss"] = value_loss.detach()
            self._last["advantage"] = advantage
            self._last["segment_mask"] = segments.mask
        flow_loss = per_seed(self._flow_loss, segments, weights, self._generators)
        self._step(self._flow_optimizer, flow_loss)
        self._last["flow_loss"] = flow_loss.detach()
        self._last["weights"] = weights
        self._ess_sum = self._ess_sum + per_seed(effective_sample_size, weights)
        self._ess_count += 1
        return self._last

    def log_points(self, updates: int) -> set[int]:
        """``log_points`` updates evenly spread from the first to the last."""
        points = np.linspace(0, updates - 1, min(updates, self.config.log_points)).round().astype(int)
        return {point + 1 for point in points.tolist()}

    @torch.no_grad()
    def log_entries(self, step: int, last: dict[str, torch.Tensor]) -> list[dict]:
        """Each seed's training-log entry after update ``step``: the flow's from that update's
        tensors, the critic's from fixed pairs of its own data and of the held-out data."""
        weights = last["weights"]
        columns = {
            "ess": self._ess_sum / max(self._ess_count, 1),
            "ess_last": per_seed(effective_sample_size, weights),
            "weight_max": weights.max(-1).values * weights.shape[-1],
            "flow_loss": last["flow_loss"],
        }
        self._ess_sum, self._ess_count = 0.0, 0
        entries = [{"update": step} for _ in self.seeds]
        if self._trains_critic:
            critic = self._critic_scores(self._logged_pairs)  # fixed pairs of the critic's own data
            columns.update(q_loss=critic["loss"], preference_loss=critic["preference_loss"])
            if self._heldout_pairs is not None:
                columns["heldout_preference_loss"] = self._critic_scores(self._heldout_pairs)["preference_loss"]
        if "advantage" in last:
            columns["value_loss"] = last["value_loss"]
        for k, entry in enumerate(entries):
            entry.update({key: float(value[k]) for key, value in columns.items()})
            if self._trains_critic:
                mask = critic["mask"][k] > 0
                q, reward = critic["q"][k][mask], critic["reward"][k][mask]
                entry.update(
                    {
                        "q_mean": float(q.mean()),
                        "q_std": float(q.std()),
                        "implied_reward_mean": float(reward.mean()),
                        "implied_reward_std": float(reward.std()),
                        "a_prime_outside": float(critic["a_prime_outside"][k][mask].mean()),
                        "target_clipped": float(critic["target_clipped"][k][mask].mean()),
                        "log_pi_mean": float(critic["log_pi"][k][mask].mean()),
                        "critic_training": float(self._critic_training[k]),
                        "critic_best_update": self._critic_best_update[k],
                    }
                )
            if "advantage" in last:
                entry["advantage_std"] = float(last["advantage"][k][last["segment_mask"][k] > 0].std())
        return entries

    def seed_agent(self, k: int) -> NOPE:
        agent = type(self)(self.config)
        agent._build({**self._dims, "salt": self.seeds[k]})
        for key, module in agent._modules().items():
            load_seed(module, self._modules()[key], k)
        agent._to(self.device)
        agent.finish()
        return agent

    # Acting and inspection -----------------------------------------------------------------

    @torch.no_grad()
    def act(self, observations: np.ndarray) -> np.ndarray:
        observations = np.ascontiguousarray(observations, dtype=np.float32)
        n, act_dim, k = observations.shape[0], self._dims["act_dim"], max(int(self.config.act_samples), 1)
        noise = observation_normals(observations, k * act_dim, salt=self._dims.get("salt", 0))
        a0 = torch.tensor(noise.reshape(n * k, act_dim), dtype=torch.float32, device=self.device)
        obs = torch.tensor(observations, device=self.device)  # copy: inputs may be read-only
        obs_k = obs.repeat_interleave(k, dim=0)
        x = _in_blocks(lambda o, a: solve_flow(self.field, o, a, self.config.ode_steps)[0], obs_k, a0)
        x = x.clamp(-1.0, 1.0)
        if k > 1:
            best = _in_blocks(self.q, obs_k, x).reshape(n, k).argmax(-1)
            x = x.reshape(n, k, act_dim)[torch.arange(n, device=self.device), best]
        action = self.bounds.from_unit(x)
        return action.cpu().numpy().astype(np.float32)

    @torch.no_grad()
    def q_values(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q(s, a) of the learned critic, [N]: for diagnostics (segment energies, eq. 7)."""
        # torch.tensor copies: the inputs may be read-only views.
        obs = torch.tensor(np.ascontiguousarray(observations, dtype=np.float32), device=self.device)
        act = torch.tensor(np.ascontiguousarray(actions, dtype=np.float32), device=self.device)
        return self.q(obs, self.bounds.to_unit(act)).cpu().numpy()

    @torch.no_grad()
    def training_weights(self, samples: Trajectories) -> dict[str, np.ndarray]:
        """The flow weights of the segment of H steps starting at each row of ``samples`` (D_U
        trajectories; the protocol's optional method), all N segments as one batch of the
        softmax (standardized and clipped as in training), and their energies E (eq. 7's
        discounted sums of Q with ``weighting = "batch"``, of Q - V with "advantage"). Uniform
        weighting has no energies. In float64: over N segments the softmax of unstandardized
        energies would underflow in float32 and tie the smallest weights at zero."""
        cfg = self.config
        if cfg.weighting == "uniform":
            return {"weights": np.full(samples.num_steps, 1.0 / samples.num_steps)}
        values = []
        for start in range(0, samples.num_steps, 65536):  # bounded memory on a whole D_U
            obs, act = (
                torch.tensor(np.asarray(x[start : start + 65536], np.float32), device=self.device)  # copies
                for x in (samples.observations, samples.actions)
            )
            value = self.q(obs, self.bounds.to_unit(act))
            if cfg.weighting == "advantage":
                value = value - self.value(obs)
            values.append(value.double())
        index, mask = samples.segment_rows(np.arange(samples.num_steps), cfg.horizon)
        step_values = torch.cat(values)[torch.as_tensor(index, device=self.device)]
        mask = torch.as_tensor(mask, device=self.device, dtype=torch.float64)
        weights = segment_weights(step_values, mask, cfg.gamma, cfg.beta, cfg.standardize, cfg.weight_clip)
        energies = masked_segment_sum(step_values, mask, cfg.gamma)
        return {"weights": weights.cpu().numpy(), "energies": energies.cpu().numpy()}

    def save(self, path) -> None:
        save_checkpoint(path, self.config, self._modules(), **self._dims)

    def load(self, path) -> None:
        checkpoint = load_checkpoint(path)
        config = checkpoint["config"]
        known = {f.name for f in dataclasses.fields(self.config_class)}
        self.config = config_from(self.config_class, {k: v for k, v in config.items() if k in known})
        self._build(checkpoint["extra"])
        for key, module in self._modules().items():
            module.load_state_dict(checkpoint["modules"][key])
        self._to(torch.device("cpu"))
        self.finish()


@dataclass
class NOPEEq8Config(NOPEConfig):
    weighting: str = "batch"  # eq. 8 as printed: softmax over the batch of sum_h gamma^h Q
    standardize: bool = False
    beta: float = 0.05


class NOPEEq8(NOPE):
    """NOPE with eq. 8 exactly as printed (softmax over the batch of the segment sums of Q), with
    the stable critic and the sampling of the default."""

    name = "nope-eq8"
    config_class = NOPEEq8Config


@dataclass
class FlowBCConfig(NOPEConfig):
    weighting: str = "uniform"  # w_i = 1/B throughout: no critic is trained


class FlowBC(NOPE):
    """NOPE's flow policy with uniform weights (NOPE's own ablation): conditional flow matching on
    D_U, sampled like NOPE; the critic is not trained."""

    name = "flow-bc"
    citation = (
        "Lipman, Chen, Ben-Hamu, Nickel, Le, Flow Matching for Generative Modeling, ICLR 2023 (as NOPE's"
        " policy, Venula et al.)"
    )
    config_class = FlowBCConfig
