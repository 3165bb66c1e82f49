"""SafeDICE: its discriminator separates D_N-like samples, its DICE weights favour the samples
least like D_N, and the agent honours the Agent protocol on a real pool."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import auc, toy_agent_data
from safeneg_bench.agents.policies import save_actor_checkpoint
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.algorithms.safedice import SafeDICE, SafeDICEConfig, safedice_alpha, safedice_reward

torch.set_num_threads(1)

SMALL = dict(hidden=(64, 64), batch_size=128)


def test_discriminator_separates_non_preferred_from_the_rest():
    data = toy_agent_data(shift=3.0)
    agent = SafeDICE(SafeDICEConfig(pretrain_fraction=1.0, discriminator_lr=1e-3, **SMALL))
    agent.fit(data, Budget("smoke", 300), seed=0)  # discriminator pretraining only
    union = data.union
    with torch.no_grad():
        logits = (
            agent.discriminator(agent._disc_input(torch.tensor(union.observations), torch.tensor(union.actions)))
            .squeeze(-1)
            .numpy()
        )
    non_preferred = union.actions[:, 0] > 0
    assert auc(logits[non_preferred], logits[~non_preferred]) > 0.95


def test_alpha_and_reward_as_the_authors_compute_them():
    logits = torch.tensor([-2.0, -1.0, 0.5, 3.0])
    alpha = safedice_alpha(logits, 1e-5)
    assert np.isclose(alpha, np.exp(-3.0) - 1e-5)
    sigma = torch.sigmoid(logits)
    expected = torch.log((1 - (1 + alpha) * sigma) / ((1 - alpha) * (1 - sigma)))
    torch.testing.assert_close(safedice_reward(logits, alpha), expected)
    assert safedice_alpha(torch.tensor([-5.0, -4.0]), 1e-5) == 1.0 - 1e-5  # running minimum starts at 1
    reward = safedice_reward(logits, alpha)
    assert (reward.diff() < 0).all()  # the more D_N-like, the lower the reward


def test_weights_larger_on_samples_least_like_non_preferred():
    data = toy_agent_data(shift=3.0)
    agent = SafeDICE(SafeDICEConfig(pretrain_fraction=0.5, discriminator_lr=1e-3, nu_lr=1e-3, **SMALL))
    agent.fit(data, Budget("smoke", 600), seed=0)
    union = data.union
    weights = agent.dice_weights(union.observations, union.actions, union.next_observations, union.terminals)
    non_preferred = union.actions[:, 0] > 0
    assert weights[~non_preferred].mean() > 1.5 * weights[non_preferred].mean()
    assert auc(weights[~non_preferred], weights[non_preferred]) > 0.9


def test_a_loaded_agent_weighs_as_the_fitted_one_and_an_actor_checkpoint_still_acts(tmp_path):
    data = toy_agent_data(shift=3.0)
    agent = SafeDICE(SafeDICEConfig(**SMALL))
    agent.fit(data, Budget("smoke", 110), seed=0)
    union = data.union
    transitions = (union.observations, union.actions, union.next_observations, union.terminals)
    agent.save(tmp_path / "safedice.pt")
    loaded = SafeDICE()
    loaded.load(tmp_path / "safedice.pt")
    np.testing.assert_array_equal(loaded.dice_weights(*transitions), agent.dice_weights(*transitions))
    np.testing.assert_array_equal(loaded.act(union.observations[:64]), agent.act(union.observations[:64]))
    # A checkpoint of the actor alone (the earlier format) loads and acts, and cannot weigh.
    save_actor_checkpoint(tmp_path / "actor.pt", agent.config, agent.actor)
    earlier = SafeDICE()
    earlier.load(tmp_path / "actor.pt")
    np.testing.assert_array_equal(earlier.act(union.observations[:64]), agent.act(union.observations[:64]))
    with pytest.raises(ValueError, match="needs the discriminator and nu"):
        earlier.dice_weights(*transitions)
    earlier.save(tmp_path / "again.pt")  # saved as it was loaded: the actor alone
    assert set(torch.load(tmp_path / "again.pt", weights_only=True)["modules"]) == {"actor"}


def test_updates_per_profile_complete():
    assert set(SafeDICE.updates_per_profile) == {"smoke", "quick", "paper"}
    assert SafeDICE.updates_per_profile["paper"] == 1_100_000


def test_normalized_weights_equal_the_authors_ratio_and_stay_finite():
    import torch

    from safeneg_bench.algorithms.safedice import normalized_weights

    advantages = torch.tensor([-1.0, 0.5, 2.0, 3.0])
    weights = torch.exp(advantages - 1)
    assert torch.allclose(normalized_weights(advantages), weights / weights.mean())
    # exp(adv - 1) overflows past ~88 (a swimmer smoke run reached it: NaN actor): the ratio must not.
    large = normalized_weights(torch.tensor([100.0, 1000.0, 0.0]))
    assert torch.isfinite(large).all() and torch.isclose(large.sum(), torch.tensor(3.0))


def test_the_actor_rate_scales_with_a_shorter_policy_phase():
    config = SafeDICEConfig()
    paper, quick = (SafeDICE.schedule(config, SafeDICE.updates_per_profile[p]) for p in ("paper", "quick"))
    assert paper == {"pretrain": 100_000, "actor_lr": 1e-5}  # the authors' 1e5 + 1e6 at 1e-5
    assert quick["pretrain"] == 1_000 and quick["actor_lr"] == 1e-3  # 1e-5 x 1e6 / 1e4, at the cap
    assert SafeDICE.schedule(config, 110_000)["actor_lr"] == 1e-4  # rate x updates constant
    assert SafeDICE.schedule(SafeDICEConfig(max_actor_lr=1e-5), 11_000)["actor_lr"] == 1e-5  # the authors' rate kept
