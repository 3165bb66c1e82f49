"""IPL with an IQL actor, then a smoke fit on the real tiny pool."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import assert_acts_like_a_policy
from test_nope import toy_preference_data

from safeneg_bench.agents.diagnostics import auc
from safeneg_bench.agents.preference import bradley_terry_loss, masked_segment_sum
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.algorithms.ipl import IPL, IPLConfig, expectile_loss

SMALL = dict(hidden=(64, 64))


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    # Small networks on shared cores: extra intra-op threads only contend (the budget is 2 cores).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_expectile_loss_at_one_half_is_half_the_squared_error():
    diff = torch.linspace(-3, 3, 13)
    torch.testing.assert_close(expectile_loss(diff, 0.5), 0.5 * diff**2)
    # tau > 0.5 penalizes under-estimates (diff > 0) more: V tends to an upper expectile.
    assert expectile_loss(torch.tensor(1.0), 0.7) > expectile_loss(torch.tensor(-1.0), 0.7)


def test_bradley_terry_loss_uses_masked_segment_sums():
    preferred = torch.tensor([[1.0, 1.0, 5.0]])
    non_preferred = torch.tensor([[0.5, 0.5, 0.5]])
    mask = torch.tensor([[1.0, 1.0, 0.0]])  # the 5 lies past the trajectory's end
    loss = bradley_terry_loss(preferred, non_preferred, mask, torch.ones(1, 3))
    assert loss.item() == pytest.approx(-np.log(1 / (1 + np.exp(-(2.0 - 1.5)))))
    torch.testing.assert_close(masked_segment_sum(preferred, mask), torch.tensor([2.0]))


def test_capped_logit_bounds_the_loss_and_releases_ranked_pairs():
    mask = torch.ones(2, 1)
    preferred = torch.tensor([[40.0], [-40.0]], requires_grad=True)  # ranked right / wrong, far out
    loss = bradley_terry_loss(preferred, torch.zeros(2, 1), mask, mask, logit_cap=2.0)
    # sigmoid(+-2) bounds the probability: the mean of softplus(-2) and softplus(2)
    assert loss.item() == pytest.approx((np.log1p(np.exp(-2.0)) + np.log1p(np.exp(2.0))) / 2)
    loss.backward()
    assert preferred.grad.abs().max().item() < 1e-6  # saturated pairs pull no further
    one = torch.ones(1, 1)
    near = bradley_terry_loss(0.1 * one, 0 * one, one, one, logit_cap=2.0)
    assert near.item() == pytest.approx(np.log1p(np.exp(-0.1)), abs=1e-3)  # small logits as eq. 1's


def test_implicit_reward_ranks_preferred_toy_segments_higher():
    data, labels = toy_preference_data()
    agent = IPL(IPLConfig(**SMALL))
    agent.fit(data, Budget("smoke", 300), seed=0)
    union = data.union
    r = agent.rewards(union.observations, union.actions, union.next_observations, union.terminals)
    segment_returns = np.array([r[s : s + 10].sum() for s in union.starts])
    assert auc(segment_returns, labels) > 0.95


@pytest.fixture(scope="module")
def fitted(tiny_data):
    agent = IPL()
    agent.fit(tiny_data, Budget("smoke", IPL.updates_per_profile["smoke"]), seed=0)
    return agent


def test_smoke_fit_acts_inside_bounds_and_deterministically(fitted, tiny_data):
    assert_acts_like_a_policy(fitted, tiny_data)


def test_save_load_round_trip(fitted, tiny_data, tmp_path):
    fitted.save(tmp_path / "ipl.pt")
    loaded = IPL()
    loaded.load(tmp_path / "ipl.pt")
    union = tiny_data.union
    obs = union.observations[:32]
    np.testing.assert_array_equal(loaded.act(obs), fitted.act(obs))
    np.testing.assert_array_equal(
        loaded.rewards(obs, union.actions[:32], union.next_observations[:32], union.terminals[:32]),
        fitted.rewards(obs, union.actions[:32], union.next_observations[:32], union.terminals[:32]),
    )
    assert loaded.config == fitted.config
