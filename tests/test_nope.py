"""NOPE, part by part, its behaviour (toy preferences, a real pool) and its variants, then a
smoke fit on the real tiny pool."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import assert_acts_like_a_policy
from gymnasium.spaces import Box

from safeneg_bench.agents.diagnostics import auc, segment_energy_auc
from safeneg_bench.agents.nn import StackedLinear
from safeneg_bench.agents.preference import SegmentBatch, hold_out, masked_segment_sum
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.registry import resolve_agent
from safeneg_bench.algorithms.nope import (
    NOPE,
    FlowBC,
    FlowBCConfig,
    NOPEConfig,
    NOPEEq8,
    NOPEEq8Config,
    VectorField,
    cfm_loss,
    effective_sample_size,
    energy_weights,
    hutchinson_divergence,
    observation_normals,
    segment_weights,
    soft_target_bound,
    solve_flow,
)
from safeneg_bench.data.views import AgentData, Trajectories

SMALL = dict(flow_hidden=(64, 64), q_hidden=(64, 64))


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    # Small networks on shared cores: extra intra-op threads only contend (the budget is 2 cores).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _trajectories(actions: list[np.ndarray], rng: np.random.Generator, obs_dim: int) -> Trajectories:
    lengths = np.array([len(a) for a in actions], dtype=np.int64)
    steps = int(lengths.sum())
    obs = rng.normal(size=(steps + 1, obs_dim)).astype(np.float32)
    terminals = np.zeros(steps, np.float32)
    timeouts = np.zeros(steps, np.float32)
    timeouts[np.cumsum(lengths) - 1] = 1.0
    return Trajectories(
        observations=obs[:-1],
        actions=np.concatenate(actions).astype(np.float32),
        next_observations=obs[1:],
        terminals=terminals,
        timeouts=timeouts,
        starts=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        lengths=lengths,
    )


def toy_preference_data(seed: int = 0, n: int = 10, length: int = 40) -> tuple[AgentData, np.ndarray]:
    """Preferred trajectories act near +0.5, non-preferred near -0.5 (1-D actions, random 2-D
    observations). D_N: n non-preferred; D_U: n preferred then n non-preferred. Returns the data
    and the hidden label of each union trajectory."""
    rng = np.random.default_rng(seed)
    act = lambda centre: np.clip(centre + 0.1 * rng.normal(size=(length, 1)), -1, 1)  # noqa: E731
    union = _trajectories([act(0.5) for _ in range(n)] + [act(-0.5) for _ in range(n)], rng, 2)
    negative = _trajectories([act(-0.5) for _ in range(n)], rng, 2)
    data = AgentData(
        "toy",
        Box(-np.inf, np.inf, (2,), np.float32),
        Box(-1.0, 1.0, (1,), np.float32),
        non_preferred=negative,
        union=union,
    )
    return data, np.array([True] * n + [False] * n)


def test_forward_jvp_equals_autodiff():
    torch.manual_seed(0)
    field = VectorField(3, 4, (16, 16))
    obs, x, t, tangent = torch.randn(5, 3), torch.randn(5, 4), torch.rand(5, 1), torch.randn(5, 4)
    value, jvp = field.forward_and_jvp(obs, x, t, tangent)
    ref_value, ref_jvp = torch.func.jvp(lambda a: field(obs, a, t), (x,), (tangent,))
    torch.testing.assert_close(value, ref_value)
    torch.testing.assert_close(jvp, ref_jvp, rtol=1e-4, atol=1e-5)


def test_hutchinson_matches_exact_divergence_on_average():
    torch.manual_seed(0)
    field = VectorField(3, 4, (32, 32))
    obs, x, t = torch.randn(4, 3), torch.randn(4, 4), torch.rand(4, 1)
    exact = torch.stack(
        [torch.trace(torch.autograd.functional.jacobian(lambda a, i=i: field(obs[i], a, t[i]), x[i])) for i in range(4)]
    ).detach()
    probes = 20_000
    with torch.no_grad():
        _, estimates = hutchinson_divergence(
            field, obs.repeat(probes, 1), x.repeat(probes, 1), t.repeat(probes, 1), torch.randn(4 * probes, 4)
        )
    estimates = estimates.reshape(probes, 4)
    stderr = estimates.std(0) / math.sqrt(probes)
    assert torch.all((estimates.mean(0) - exact).abs() < 4 * stderr + 1e-4)


def test_cfm_loss_of_the_exact_field_is_zero():
    # Data a_1 = c (a point mass): on the OT path a_t = (1 - (1 - s) t) a_0 + t c the conditional
    # field is a function of (a_t, t) alone, so the marginal field equals it exactly.
    sigma_min, c = 1e-3, torch.tensor([0.3, -0.7])
    exact = lambda obs, a, t: c - (1 - sigma_min) * (a - t * c) / (1 - (1 - sigma_min) * t)  # noqa: E731
    obs, actions = torch.zeros(8, 5, 1), c.expand(8, 5, 2)
    mask = torch.ones(8, 5)
    mask[0, 3:] = 0
    weights = torch.full((8,), 1 / 8)
    generator = torch.Generator().manual_seed(0)
    assert cfm_loss(exact, obs, actions, mask, weights, sigma_min, generator).item() < 1e-9
    wrong = lambda obs, a, t: exact(obs, a, t) + 0.1  # noqa: E731
    assert cfm_loss(wrong, obs, actions, mask, weights, sigma_min, generator).item() == pytest.approx(0.02, rel=1e-4)


def test_energy_weights_are_a_softmax_of_discounted_segment_sums():
    q = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 9.0]])
    mask = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    energies = masked_segment_sum(q, mask, 0.9)
    torch.testing.assert_close(energies, torch.tensor([1 + 1.8 + 0.81 * 3, 0.0]))
    weights = energy_weights(q, mask, 0.9, beta=2.0)
    torch.testing.assert_close(weights, torch.softmax(2.0 * energies, 0))
    assert weights.sum().item() == pytest.approx(1.0)


def test_weights_uniform_in_warmup_then_sum_to_one():
    data, _ = toy_preference_data()
    agent = NOPE(NOPEConfig(**SMALL))
    agent.start([data], [0], updates=1000)  # a stack of one seed, as fit trains
    assert agent._warmup == 10  # 1% of the updates (Fig. 3: 1e4 of 1e6): updates 1 to 10
    rng = np.random.default_rng(0)
    segments = SegmentBatch.stack([SegmentBatch.from_segments(data.union.sample_segments(rng, 32, 10), agent.device)])
    torch.testing.assert_close(agent._segment_weights(segments, 10), torch.full((1, 32), 1 / 32))
    for step in range(1, 31):
        agent.update(step)
    weights = agent._segment_weights(segments, 11)
    assert weights.sum().item() == pytest.approx(1.0, abs=1e-5)
    assert weights.std().item() > 0  # not uniform once Q is learned


def test_warmup_does_not_train_q():
    data, _ = toy_preference_data()
    agent = NOPE(NOPEConfig(**SMALL))
    agent.start([data], [0], updates=1000)
    before = [p.clone() for p in agent.q.parameters()]
    for step in range(1, agent._warmup + 1):
        agent.update(step)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.q.parameters()))
    agent.update(agent._warmup + 1)
    assert not all(torch.equal(a, b) for a, b in zip(before, agent.q.parameters()))


def test_q_ranks_preferred_toy_segments_higher():
    data, labels = toy_preference_data()
    agent = NOPE(NOPEConfig(**SMALL))
    agent.fit(data, Budget("smoke", 300), seed=0)
    union = data.union
    q = agent.q_values(union.observations, union.actions)
    energies = np.array([q[s : s + 10].sum() for s, n in zip(union.starts, union.lengths)])
    assert auc(energies, labels) > 0.95


def test_log_pi_of_a_flow_trained_on_a_gaussian_matches_its_density():
    torch.manual_seed(0)
    mu, sd, sigma_min = 0.3, 0.4, 1e-3
    field = VectorField(1, 1, (64, 64))
    optimizer = torch.optim.Adam(field.parameters(), lr=3e-3)
    generator = torch.Generator().manual_seed(0)
    obs, mask, weights = torch.zeros(256, 1, 1), torch.ones(256, 1), torch.full((256,), 1 / 256)
    for _ in range(1500):
        actions = mu + sd * torch.randn(256, 1, 1, generator=generator)
        loss = cfm_loss(field, obs, actions, mask, weights, sigma_min, generator)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        a0 = torch.randn(4000, 1, generator=generator)
        samples, log_pi = solve_flow(field, torch.zeros(4000, 1), a0, 50, generator)
    true_log_p = -0.5 * ((samples - mu) / sd) ** 2 - math.log(sd * math.sqrt(2 * math.pi))
    assert samples.mean().item() == pytest.approx(mu, abs=0.05)
    assert samples.std().item() == pytest.approx(sd, abs=0.05)
    # The Hutchinson probe makes each log pi noisy but unbiased: compare averages, and
    # per sample through the correlation.
    assert (log_pi - true_log_p.squeeze(-1)).mean().abs().item() < 0.1
    assert np.corrcoef(log_pi.numpy(), true_log_p.squeeze(-1).numpy())[0, 1] > 0.6


def test_segment_weights_batch_advantage_standardize_and_clip():
    values = torch.tensor([[1.0, 1.0], [0.0, 0.0], [-1.0, 3.0]])
    mask = torch.ones(3, 2)
    torch.testing.assert_close(segment_weights(values, mask, 0.9, 0.5), energy_weights(values, mask, 0.9, 0.5))
    energies = masked_segment_sum(values, mask, 0.9)
    standardized = segment_weights(values, mask, 0.9, 0.5, standardize=True)
    torch.testing.assert_close(standardized, torch.softmax(0.5 * energies / energies.std(), 0))
    # Scaling Q (hence the advantages) leaves standardized weights unchanged.
    torch.testing.assert_close(segment_weights(100 * values, mask, 0.9, 0.5, standardize=True), standardized)
    clipped = segment_weights(values, mask, 0.9, 5.0, clip=1.2)
    assert clipped.sum().item() == pytest.approx(1.0) and clipped.max() < torch.softmax(5.0 * energies, 0).max()
    assert effective_sample_size(torch.full((8,), 1 / 8)).item() == pytest.approx(8.0)
    assert effective_sample_size(torch.tensor([1.0, 0.0, 0.0])).item() == pytest.approx(1.0)


def test_soft_target_bound_is_ipls_chi_square_bound():
    assert soft_target_bound(0.5, 0.99) == pytest.approx(200.0)


def test_observation_normals_depend_on_the_row_alone():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4000, 7)).astype(np.float32)
    draws = observation_normals(obs, 3, salt=5)
    assert draws.shape == (4000, 3)
    assert abs(draws.mean()) < 0.05 and abs(draws.std() - 1) < 0.05
    assert abs(np.corrcoef(draws[:, 0], draws[:, 1])[0, 1]) < 0.05
    np.testing.assert_array_equal(observation_normals(obs, 1, salt=5)[:, 0], draws[:, 0])
    order = rng.permutation(4000)
    np.testing.assert_array_equal(observation_normals(obs[order], 3, salt=5), draws[order])
    np.testing.assert_array_equal(observation_normals(obs[17:18], 3, salt=5), draws[17:18])
    assert not np.allclose(observation_normals(obs[:10], 3, salt=6), draws[:10])  # the training seed matters


def _fit(agent_class, data, updates, seed=0, **overrides):
    agent = agent_class(agent_class.config_class(**{**SMALL, **overrides}))
    return agent, agent.fit(data, Budget("smoke", updates), seed=seed)


def test_default_moves_the_toy_policy_to_the_preferred_mode():
    # D_U acts at +0.5 (preferred) and -0.5 (non-preferred) half and half, D_N at -0.5: only the
    # weighting can move the policy off the union's mixture (flow BC's mean stays near 0).
    data, _ = toy_preference_data()
    obs = data.union.observations
    nope, log = _fit(NOPE, data, 600)
    assert abs(nope.act(obs).mean() - 0.5) < 0.2
    flow_bc, _ = _fit(FlowBC, data, 600)
    assert abs(flow_bc.act(obs).mean()) < 0.15


def test_training_log_contract_and_ess_floor():
    data, _ = toy_preference_data()
    _, log = _fit(NOPE, data, 400)
    assert len(log) >= 20 and log[-1]["update"] == 400 and log[0]["update"] == 1
    updates = [entry["update"] for entry in log]
    assert updates == sorted(set(updates)) and max(np.diff(updates)) <= 2 * 400 / (len(log) - 1)
    for entry in log:
        assert isinstance(entry["update"], int)
        for key in (
            "q_std",
            "implied_reward_mean",
            "implied_reward_std",
            "ess",
            "flow_loss",
            "q_loss",
            "heldout_preference_loss",
        ):
            assert isinstance(entry[key], float) and math.isfinite(entry[key]), (key, entry)
    # ESS of the 64 flow weights: 64 in the warm-up, then above a floor (eq. 8 as printed falls to 1-2).
    assert log[0]["ess"] == pytest.approx(64.0)
    assert min(entry["ess"] for entry in log) > 16


def test_hold_out_splits_each_set_by_trajectory():
    data, _ = toy_preference_data(n=10)  # D_U 20 trajectories, D_N 10
    kept, held = hold_out(data, 0.1, np.random.default_rng(0))
    assert (kept.union.num_trajectories, held.union.num_trajectories) == (18, 2)
    assert (kept.non_preferred.num_trajectories, held.non_preferred.num_trajectories) == (9, 1)
    for part in ("union", "non_preferred"):
        whole, a, b = (getattr(d, part).observations for d in (data, kept, held))
        rows = {row.tobytes() for row in whole}
        assert len(a) + len(b) == len(whole) and {r.tobytes() for r in a} | {r.tobytes() for r in b} == rows
        assert not {r.tobytes() for r in a} & {r.tobytes() for r in b}  # whole trajectories, no step shared
    assert hold_out(data, 0.0, np.random.default_rng(0)) == (data, None)
    one = toy_preference_data(n=1)[0]  # D_N of one trajectory: nothing to spare
    assert hold_out(one, 0.5, np.random.default_rng(0))[1] is None


def test_critic_stops_at_its_lowest_heldout_loss_and_keeps_that_critic():
    data, _ = toy_preference_data(n=20)
    config = NOPEConfig(**SMALL, warmup_fraction=0.05, heldout_every=10, critic_patience=3)
    agent = NOPE(config)
    agent.start([data], [0], 800)
    scores, frozen, score = {}, None, agent._critic_scores

    def recorded(pairs):  # the held-out losses the stopping rule reads
        out = score(pairs)
        scores[step] = float(out["preference_loss"][0])
        return out

    agent._critic_scores = recorded
    for step in range(1, 801):
        agent.update(step)
        if frozen is None and not agent._critic_training[0]:
            frozen = step
            parameters = [p.detach().clone() for p in agent._critic_parameters()]
    assert frozen is not None and frozen < 800
    best = min(scores, key=scores.get)
    assert agent._critic_best_update[0] == best and frozen == best + 3 * 10  # three scorings without a new best
    assert all(torch.equal(a, b) for a, b in zip(parameters, agent._critic_parameters()))  # held since
    assert scores[best] < math.log(2)  # it ranks pairs from trajectories it never trained on


def test_soft_target_clamps_a_prime_and_clips_to_the_bound():
    data, _ = toy_preference_data()
    agent = NOPE(NOPEConfig(**SMALL))
    agent.start([data], [0], updates=100)  # stacked networks of one seed: inputs [1, N, ...]
    next_obs = torch.tensor(data.union.next_observations[None, :64])
    bound = soft_target_bound(agent.config.reward_l2, agent.config.gamma)
    with torch.no_grad():
        agent.field.net[-1].bias.fill_(20.0)  # the ODE ends far outside [-1, 1]
    out = agent._soft_target(next_obs, torch.zeros(1, 64), [torch.Generator().manual_seed(0)])
    assert out["a_prime_outside"].mean().item() == 1.0
    # Q_hat is evaluated at the clamped a' (the box's corner here), not at the raw ODE end point.
    corner = agent.q_target(next_obs, torch.ones(1, 64, 1))
    torch.testing.assert_close(out["soft"], corner - agent.config.alpha * out["log_pi"])
    with torch.no_grad():
        for layer in agent.q_target.net:
            if isinstance(layer, StackedLinear):
                layer.weight.mul_(30.0)  # Q_hat far beyond the bound
    out = agent._soft_target(next_obs, torch.zeros(1, 64), [torch.Generator().manual_seed(0)])
    assert out["soft"].abs().max().item() <= bound + 1e-3 and out["target_clipped"].mean().item() > 0


def test_full_gradient_critic_differentiates_its_next_state_values():
    data, _ = toy_preference_data()
    next_obs = torch.tensor(data.union.next_observations[None, :64])
    grads = []
    for target_network in (True, False):
        agent = NOPE(NOPEConfig(**SMALL, target_network=target_network))
        agent.start([data], [0], updates=100)
        out = agent._soft_target(next_obs, torch.zeros(1, 64), [torch.Generator().manual_seed(0)])
        assert out["soft"].requires_grad is not target_network
        if not target_network:
            out["soft"].sum().backward()
            grads = [p.grad for p in agent.q.parameters()]
    # Q itself stands in for the Polyak copy, so a Q step sees what it does to r at s' too.
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)


@pytest.mark.slow
def test_critic_stays_bounded_on_a_real_pool(tiny_data):
    # Real Point-Circle2 trajectories; the implied reward stays of order 1 and Q near the scale
    # r / (1 - gamma) that eq. 6's balance sets (docs/agents/nope.md).
    _, log = _fit(NOPE, tiny_data, 2000)
    assert max(entry["q_std"] for entry in log) < 10.0
    assert max(abs(entry["implied_reward_mean"]) for entry in log) < 1.0
    assert max(entry["implied_reward_std"] for entry in log) < 2.0
    assert min(entry["ess"] for entry in log) > 16


@pytest.mark.slow
def test_full_gradient_critic_keeps_fitting_its_preferences_on_a_real_pool(tiny_data):
    # With the Polyak copy as a constant the critic's loss on its own pairs turns upward after a
    # few hundred updates (docs/agents/nope.md); following the full gradient, it keeps falling.
    _, log = _fit(NOPE, tiny_data, 2000, target_network=False, heldout_fraction=0.0)
    trained = [entry["preference_loss"] for entry in log if entry["update"] > 20]
    assert trained[-1] < math.log(2) and trained[-1] <= min(trained[: len(trained) // 2]) + 0.02
    assert max(entry["q_std"] for entry in log) < 5.0


def test_act_is_a_pure_function_of_each_observation_row():
    data, _ = toy_preference_data()
    agent, _ = _fit(NOPE, data, 30)
    obs = data.union.observations[:50]
    actions = agent.act(obs)
    np.testing.assert_array_equal(agent.act(obs), actions)
    order = np.random.default_rng(0).permutation(50)
    np.testing.assert_array_equal(agent.act(obs[order]), actions[order])
    np.testing.assert_array_equal(agent.act(obs[7:8]), actions[7:8])
    np.testing.assert_array_equal(
        agent.act(np.concatenate([obs[3:4], data.union.observations[100:300]]))[:1], actions[3:4]
    )
    # Noise from the source N(0, I), not a_0 = 0: actions differ from those of a zero start.
    with torch.no_grad():
        a0_zero, _ = solve_flow(agent.field, torch.tensor(obs), torch.zeros(50, 1), agent.config.ode_steps)
    assert not np.allclose(actions, a0_zero.clamp(-1, 1).numpy(), atol=1e-3)


def test_best_of_k_acting_picks_the_highest_q_sample():
    data, _ = toy_preference_data()
    agent, _ = _fit(NOPE, data, 30, act_samples=4)
    obs = data.union.observations[:20]
    actions = agent.act(obs)
    np.testing.assert_array_equal(agent.act(obs[::-1]), actions[::-1])
    single = NOPE(NOPEConfig(**{**SMALL, "act_samples": 1}))
    single.__dict__.update({k: v for k, v in agent.__dict__.items() if k != "config"})
    assert np.all(agent.q_values(obs, actions) >= single.q_values(obs, single.act(obs)) - 1e-6)


def test_variants_are_registered_with_their_own_defaults():
    assert resolve_agent("nope-eq8").load() is NOPEEq8 and resolve_agent("flow-bc").load() is FlowBC
    assert (NOPE.name, NOPEEq8.name, FlowBC.name) == ("nope", "nope-eq8", "flow-bc")
    assert NOPEConfig().weighting == "advantage"
    assert (NOPEEq8Config().weighting, NOPEEq8Config().standardize) == ("batch", False)
    assert FlowBCConfig().weighting == "uniform"
    for cls in (NOPEEq8, FlowBC):
        assert cls.updates_per_profile == NOPE.updates_per_profile


def test_flow_bc_trains_no_critic(tmp_path):
    data, _ = toy_preference_data()
    agent = FlowBC(FlowBCConfig(**SMALL))
    agent.start([data], [0], updates=100)
    before = [p.clone() for p in agent.q.parameters()]
    for step in range(1, 21):
        agent.update(step)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.q.parameters()))
    agent.finish()
    agent = agent.seed_agent(0)
    agent.save(tmp_path / "flow_bc.pt")
    loaded = FlowBC()
    loaded.load(tmp_path / "flow_bc.pt")
    assert loaded.config == agent.config
    np.testing.assert_array_equal(loaded.act(data.union.observations[:16]), agent.act(data.union.observations[:16]))


@pytest.fixture(scope="module")
def fitted(tiny_data):
    agent = NOPE()
    agent.fit(tiny_data, Budget("smoke", NOPE.updates_per_profile["smoke"]), seed=0)
    return agent


def test_smoke_fit_acts_inside_bounds_and_deterministically(fitted, tiny_data):
    actions = assert_acts_like_a_policy(fitted, tiny_data)
    np.testing.assert_array_equal(fitted.act(tiny_data.union.observations[:3]), actions[:3])  # batch-independent


def test_save_load_round_trip(fitted, tiny_data, tmp_path):
    fitted.save(tmp_path / "nope.pt")
    loaded = NOPE()
    loaded.load(tmp_path / "nope.pt")
    obs = tiny_data.union.observations[:32]
    np.testing.assert_array_equal(loaded.act(obs), fitted.act(obs))
    np.testing.assert_array_equal(
        loaded.q_values(obs, tiny_data.union.actions[:32]), fitted.q_values(obs, tiny_data.union.actions[:32])
    )
    assert loaded.config == fitted.config


def test_segment_energy_auc_runs_on_the_real_pool(fitted, tiny_pool, tiny_split):
    result = segment_energy_auc(fitted.q_values, tiny_pool, tiny_split, horizon=10)
    assert 0.0 <= result["segment_auc"] <= 1.0 and 0.0 <= result["trajectory_auc"] <= 1.0
    assert result["n_union_trajectories"] == len(tiny_split.union)
