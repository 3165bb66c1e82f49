"""How well an agent's training weights pick the preferred part of its union set: computed by the
harness once training is done, against the pool's hidden labels, which the agent never sees.

An agent that weights its data (NOPE, DWBC, SafeDICE) reports, through the protocol's optional
``training_weights``, the weight its training gives each sample of its own D_U (the transition at
each row, or the segment starting there) and, where it has them, the energies the weights come
from. Each sample is labelled by its trajectory's hidden label (preferred or not), and scored:

- ``weight_auc``: P[a preferred sample outweighs a non-preferred one] (Mann-Whitney; 0.5 is no
  signal, 1 a perfect ranking), and ``energy_auc`` the same for the energies;
- ``preferred_weight_share``: the preferred samples' share of the total weight, beside
  ``preferred_sample_share``, their share of the samples (what uniform weights give): the
  mechanism works where the first exceeds the second;
- ``effective_sample_size``: (sum w)^2 / sum w^2 of the weights, out of ``samples`` (how much of
  D_U the weighted loss still learns from).

A trajectory's label says nothing about which of its steps are safe: most of a non-preferred
trajectory's segments carry no cost. Given D_U's hidden per-step costs, each sample is also
labelled cost-free when the :data:`COST_WINDOW` steps from it (within its trajectory) carry no
cost, and scored the same way: ``cost_free_weight_auc`` (a cost-free sample outweighs a costly
one), ``cost_free_weight_share`` beside ``cost_free_sample_share``.

Since training draws D_U's rows uniformly (segments start at a uniform row), these are the
weighted loss's own proportions. AUCs are None where D_U holds one label only. They are computed
on at most :data:`MAX_TRAJECTORIES` of D_U's trajectories, spread evenly over it: all of a 500-
trajectory D_U of 1000 steps costs 12-19 s a seed, more than a demo's job can spare, and a rank
statistic and two shares need far fewer samples.
"""

from __future__ import annotations

import numpy as np

from safeneg_bench.agents.diagnostics import auc
from safeneg_bench.agents.process import AgentProcess
from safeneg_bench.data.views import Trajectories

MAX_TRAJECTORIES = 50
# Steps from a sample that its cost label reads: NOPE's segment length H (eq. 7's default, 10),
# so a segment weight is scored by the segment it weights.
COST_WINDOW = 10


def cost_free(step_costs: np.ndarray, samples: Trajectories, window: int = COST_WINDOW) -> np.ndarray:
    """Per row of ``samples``: True where the ``window`` steps from it, cut at its trajectory's
    end, carry no cost (``step_costs``: one per row)."""
    step_costs = np.asarray(step_costs, np.float64)
    free = np.empty(samples.num_steps, bool)
    for start, length in zip(samples.starts, samples.lengths):
        total = np.concatenate([[0.0], np.cumsum(step_costs[start : start + length] > 0)])
        rows = np.arange(length)
        free[start : start + length] = total[np.minimum(rows + window, length)] == total[rows]
    return free


def weight_scores(
    weights: np.ndarray, preferred: np.ndarray, energies: np.ndarray | None = None, free: np.ndarray | None = None
) -> dict:
    """The scores of one set of per-sample weights (and energies) against the samples' labels
    (and, with ``free``, against whether each sample's next steps are cost-free)."""
    weights, preferred = np.asarray(weights, np.float64), np.asarray(preferred, bool)
    both_labels = preferred.any() and not preferred.all()
    normalized = weights / weights.sum()
    scores = {
        "samples": int(len(weights)),
        "preferred_sample_share": float(preferred.mean()),
        "preferred_weight_share": float(normalized[preferred].sum()),
        "effective_sample_size": float(1.0 / np.sum(normalized**2)),
        "weight_auc": auc(weights, preferred) if both_labels else None,
    }
    if energies is not None:
        scores["energy_auc"] = auc(energies, preferred) if both_labels else None
    if free is not None:
        free = np.asarray(free, bool)
        scores["cost_free_sample_share"] = float(free.mean())
        scores["cost_free_weight_share"] = float(normalized[free].sum())
        scores["cost_free_weight_auc"] = auc(weights, free) if free.any() and not free.all() else None
    return scores


def weight_diagnostics(
    agent: AgentProcess,
    union: Trajectories,
    preferred: np.ndarray,
    seed_index: int = 0,
    step_costs: np.ndarray | None = None,
) -> dict:
    """Seed ``seed_index``'s weights on its D_U view ``union`` scored against ``preferred``, the
    hidden label of each of the view's trajectories (``pool.preferred[split.union]``: the view keeps
    that order), and against ``step_costs``, the view's hidden per-step costs, where given; {} for
    an agent without ``training_weights``."""
    if not agent.info.get("training_weights"):
        return {}
    if len(preferred) != union.num_trajectories:
        raise ValueError(f"{len(preferred)} labels for a view of {union.num_trajectories} trajectories")
    chosen = np.unique(np.linspace(0, union.num_trajectories - 1, min(MAX_TRAJECTORIES, union.num_trajectories)))
    chosen = chosen.round().astype(np.int64)
    sample = union.subset(chosen)
    reply = agent.training_weights(sample, seed_index)
    free = None
    if step_costs is not None:
        if len(step_costs) != union.num_steps:
            raise ValueError(f"{len(step_costs)} step costs for a view of {union.num_steps} steps")
        free = cost_free(np.asarray(step_costs)[union.rows(chosen)], sample)
    labels = np.repeat(preferred[chosen], sample.lengths)
    return weight_scores(reply["weights"], labels, reply.get("energies"), free)
