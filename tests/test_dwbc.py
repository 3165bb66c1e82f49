"""DWBC: the PU discriminator learns non-preferred-ness, its BC weights turn the policy away from
D_N-like actions, and the agent honours the Agent protocol on a real pool."""

from __future__ import annotations

import numpy as np
import torch

from helpers import GOOD, auc, toy_agent_data
from safeneg_bench.agents.policies import TanhGaussianActor
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.algorithms.dwbc import DWBC, Discriminator, DWBCConfig, policy_weights, pu_loss, rescale_log_pi

torch.set_num_threads(1)


def test_pu_discriminator_separates_non_preferred_from_the_rest():
    torch.manual_seed(0)
    data = toy_agent_data()
    neg, union = data.non_preferred, data.union
    cfg = DWBCConfig()
    actor = TanhGaussianActor(2, 1, (32,), np.array([-1.0]), np.array([1.0]), mean_clip=cfg.mean_clip)
    disc = Discriminator(2, 1, 32, 32, cfg.discriminator_clip)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)

    def score(part, rows):
        obs, act = torch.tensor(part.observations[rows]), torch.tensor(part.actions[rows])
        return disc(obs, act, rescale_log_pi(actor.log_prob_per_dim(obs, act), cfg.log_pi_range))

    for _ in range(300):
        loss = pu_loss(score(neg, neg.sample_steps(rng, 128)), score(union, union.sample_steps(rng, 128)), cfg.eta)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        d = score(union, np.arange(union.num_steps)).numpy()
    non_preferred = union.actions[:, 0] > 0
    assert d[non_preferred].mean() > 0.6 and d[~non_preferred].mean() < 0.3
    assert auc(d[non_preferred], d[~non_preferred]) > 0.95


def test_policy_weights_decrease_with_non_preferredness_and_stay_positive():
    d = torch.linspace(0.1, 0.9, 81)
    w = policy_weights(d, alpha=7.5, eta=0.5)
    assert (w > 0).all() and (w.diff() < 0).all()
    assert w[0] / w[-1] > 50  # the most preferred-looking sample counts far more than the least


def test_dwbc_policy_turns_away_from_non_preferred_actions():
    data = toy_agent_data()
    agent = DWBC(
        DWBCConfig(
            learning_rate=1e-3,
            policy_weight_decay=0.0,
            discriminator_updates=600,  # every iteration of the 600
            actor_hidden=(64, 64),
            batch_size=128,
        )
    )
    agent.fit(data, Budget("smoke", 600), seed=0)
    actions = agent.act(data.union.observations[:200])
    # Plain BC on D_U would average the two modes (about 0); DWBC should follow the GOOD mode.
    assert actions.mean() < GOOD / 2


def test_updates_per_profile_complete():
    assert set(DWBC.updates_per_profile) == {"smoke", "quick", "paper"}
    assert DWBC.updates_per_profile["paper"] == 500_000


def test_the_discriminator_gets_the_authors_5000_updates_whatever_the_budget():
    config = DWBCConfig()
    assert DWBC.schedule(config, DWBC.updates_per_profile["paper"]) == {"discriminator_every": 100}  # the authors'
    assert DWBC.schedule(config, DWBC.updates_per_profile["quick"]) == {"discriminator_every": 10}
    assert DWBC.schedule(config, DWBC.updates_per_profile["smoke"]) == {"discriminator_every": 1}
