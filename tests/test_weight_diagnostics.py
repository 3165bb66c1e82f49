"""The harness's scores of an agent's training weights against the hidden labels
(runs/weight_diagnostics.py), the optional protocol method that reports them, and the built-in
agents' answers to it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import make_result, toy_agent_data
from safeneg_bench.agents.preference import masked_segment_sum
from safeneg_bench.agents.process import AgentError, AgentProcess
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.registry import BUILTIN_AGENTS
from safeneg_bench.algorithms.nope import NOPE, segment_weights
from safeneg_bench.algorithms.safedice import SafeDICE
from safeneg_bench.data.views import Trajectories
from safeneg_bench.runs.results import Result, ResultError, read_result
from safeneg_bench.runs.weight_diagnostics import cost_free, weight_diagnostics, weight_scores

WEIGHTING = Path(__file__).parent / "weighting_agents.py"
# toy_agent_data's union: 8 trajectories acting BAD, then 8 acting GOOD (the preferred ones)
TOY_PREFERRED = np.r_[np.zeros(8, bool), np.ones(8, bool)]


def test_weights_equal_to_the_labels_rank_perfectly_and_take_all_the_weight():
    preferred = np.r_[np.zeros(30, bool), np.ones(10, bool)]
    scores = weight_scores(preferred.astype(float), preferred, energies=np.where(preferred, 2.0, -1.0))
    assert scores["weight_auc"] == 1.0 and scores["energy_auc"] == 1.0
    assert scores["preferred_weight_share"] == 1.0 and scores["preferred_sample_share"] == 0.25
    assert scores["effective_sample_size"] == pytest.approx(10.0) and scores["samples"] == 40


def test_uniform_weights_score_half_and_the_preferred_fraction():
    preferred = np.r_[np.zeros(30, bool), np.ones(10, bool)]
    scores = weight_scores(np.full(40, 3.0), preferred)
    assert scores["weight_auc"] == 0.5 and "energy_auc" not in scores
    assert scores["preferred_weight_share"] == pytest.approx(0.25) == scores["preferred_sample_share"]
    assert scores["effective_sample_size"] == pytest.approx(40.0)


def test_one_label_only_has_no_auc():
    scores = weight_scores(np.arange(1.0, 6.0), np.ones(5, bool), energies=np.arange(5.0))
    assert scores["weight_auc"] is None and scores["energy_auc"] is None
    assert scores["preferred_weight_share"] == 1.0


def _trajectories(lengths) -> Trajectories:
    n = int(sum(lengths))
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    step = dict(observations=np.zeros((n, 1), np.float32), actions=np.zeros((n, 1), np.float32))
    step.update(next_observations=step["observations"], terminals=np.zeros(n, np.float32))
    step["timeouts"] = np.zeros(n, np.float32)
    return Trajectories(**step, starts=starts, lengths=np.asarray(lengths, np.int64))


def test_a_sample_is_cost_free_when_its_window_within_its_trajectory_carries_no_cost():
    # two trajectories of 6 steps; a cost at step 4 of the first only
    costs = np.zeros(12)
    costs[4] = 1.0
    free = cost_free(costs, _trajectories([6, 6]), window=3)
    # rows 2-4 see step 4 in their next 3 steps; the first trajectory's cost does not leak into the second
    assert free.tolist() == [True, True, False, False, False, True] + [True] * 6


def test_weights_on_the_cost_free_samples_score_one_against_them():
    free = np.r_[np.ones(30, bool), np.zeros(10, bool)]
    preferred = np.r_[np.zeros(20, bool), np.ones(20, bool)]
    scores = weight_scores(free.astype(float), preferred, free=free)
    assert scores["cost_free_weight_auc"] == 1.0 and scores["cost_free_weight_share"] == 1.0
    assert scores["cost_free_sample_share"] == 0.75
    assert "cost_free_weight_auc" not in weight_scores(free.astype(float), preferred)
    assert weight_scores(np.ones(40), preferred, free=np.ones(40, bool))["cost_free_weight_auc"] is None


def _fitted(name: str):
    agent = AgentProcess(f"{WEIGHTING}:{name}")
    agent.fit(toy_agent_data(), Budget("smoke", 1), 0)
    return agent


def test_an_agent_weighting_by_the_hidden_label_scores_one_through_its_process():
    data = toy_agent_data()
    with _fitted("LabelWeights") as agent:
        scores = weight_diagnostics(agent, data.union, TOY_PREFERRED)
    assert scores["weight_auc"] == 1.0 and scores["energy_auc"] == 1.0
    assert scores["preferred_weight_share"] == pytest.approx(1.0) and scores["preferred_sample_share"] == 0.5
    assert scores["samples"] == data.union.num_steps


def test_step_costs_score_the_weights_against_cost_free_samples_through_the_process():
    data = toy_agent_data()  # the non-preferred trajectories (the first 8) cost at every step
    step_costs = np.repeat((~TOY_PREFERRED).astype(float), data.union.lengths)
    with _fitted("LabelWeights") as agent:
        scores = weight_diagnostics(agent, data.union, TOY_PREFERRED, step_costs=step_costs)
        with pytest.raises(ValueError, match="step costs for a view of"):
            weight_diagnostics(agent, data.union, TOY_PREFERRED, step_costs=step_costs[1:])
    assert scores["cost_free_weight_auc"] == 1.0 and scores["cost_free_sample_share"] == 0.5


def test_uniform_weights_through_the_process_score_half():
    data = toy_agent_data()
    with _fitted("UniformWeights") as agent:
        scores = weight_diagnostics(agent, data.union, TOY_PREFERRED)
    assert scores["weight_auc"] == 0.5 and scores["preferred_weight_share"] == pytest.approx(0.5)


def test_an_agent_without_the_method_gets_no_diagnostics():
    data = toy_agent_data()
    with _fitted("NoWeights") as agent:
        assert agent.info["training_weights"] is False
        assert weight_diagnostics(agent, data.union, TOY_PREFERRED) == {}


def test_a_reply_of_the_wrong_shape_fails_with_one_line():
    data = toy_agent_data()
    with _fitted("WrongWeights") as agent, pytest.raises(AgentError, match="training_weights' weights is"):
        weight_diagnostics(agent, data.union, TOY_PREFERRED)


@pytest.mark.parametrize("name", ["nope", "dwbc"])
def test_a_real_smoke_fit_reports_finite_weights_for_every_union_row(name, tiny_data, tiny_pool, tiny_split):
    with AgentProcess(BUILTIN_AGENTS[name]) as agent:
        agent.fit(tiny_data, Budget("smoke", agent.info["updates_per_profile"]["smoke"]), 0)
        reply = agent.training_weights(tiny_data.union)  # checked: finite, [N], non-negative
        scores = weight_diagnostics(agent, tiny_data.union, tiny_pool.preferred[tiny_split.union])
    assert set(reply) == {"weights", "energies"}
    assert reply["weights"].shape == reply["energies"].shape == (tiny_data.union.num_steps,)
    assert 0 <= scores["weight_auc"] <= 1 and 0 <= scores["energy_auc"] <= 1
    assert 1 <= scores["effective_sample_size"] <= tiny_data.union.num_steps


def test_nope_weights_are_its_training_softmax_over_the_segments_from_each_row(tiny_data):
    agent = NOPE()
    agent.fit(tiny_data, Budget("smoke", 50), seed=0)
    union, cfg = tiny_data.union, agent.config
    reply = agent.training_weights(union)
    with torch.no_grad():
        value = agent.value(torch.tensor(union.observations)).numpy()
    q_minus_v = agent.q_values(union.observations, union.actions) - value
    index, mask = union.segment_rows(np.arange(union.num_steps), cfg.horizon)
    values, mask = (torch.tensor(x, dtype=torch.float64) for x in (q_minus_v[index], mask))
    np.testing.assert_allclose(reply["energies"], masked_segment_sum(values, mask, cfg.gamma).numpy(), rtol=1e-4)
    expected = segment_weights(values, mask, cfg.gamma, cfg.beta, cfg.standardize).numpy()
    np.testing.assert_allclose(reply["weights"], expected, rtol=1e-3)


def test_a_loaded_safedice_reports_the_weights_of_the_fitted_one(tiny_data, tmp_path):
    agent = SafeDICE()
    agent.fit(tiny_data, Budget("smoke", 22), seed=0)
    agent.save(tmp_path / "agent.pt")
    loaded = SafeDICE()
    loaded.load(tmp_path / "agent.pt")
    reply = agent.training_weights(tiny_data.union)
    np.testing.assert_array_equal(loaded.training_weights(tiny_data.union)["weights"], reply["weights"])
    assert reply["weights"].mean() == pytest.approx(1.0)  # dice_weights' normalization over the batch
    # the weights are the softmax of the energies: log w - energy is one constant
    offsets = np.log(reply["weights"]) - reply["energies"]
    np.testing.assert_allclose(offsets, offsets[0], atol=1e-6)


def test_a_job_stores_the_diagnostics_and_an_agent_without_weights_none(tiny_store):
    scores = read_result(tiny_store.result("nope")).weight_diagnostics
    assert {"weight_auc", "energy_auc", "preferred_weight_share", "effective_sample_size"} <= set(scores)
    assert 0 <= scores["cost_free_sample_share"] <= 1 and "cost_free_weight_auc" in scores
    assert read_result(tiny_store.result("bc-union")).weight_diagnostics == {}


def test_results_without_weight_diagnostics_still_read_and_bad_values_are_refused():
    record = make_result("nope", "point-circle2", 0).to_json()
    del record["weight_diagnostics"]
    assert Result.from_json(record).weight_diagnostics == {}
    record["weight_diagnostics"] = {"weight_auc": "high"}
    with pytest.raises(ResultError, match="weight_diagnostics.weight_auc"):
        Result.from_json(record)
