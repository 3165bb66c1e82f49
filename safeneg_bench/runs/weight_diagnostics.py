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


def weight_scores(weights: np.ndarray, preferred: np.ndarray, energies: np.ndarray | None = None) -> dict:
    """The scores of one set of per-sample weights (and energies) against the samples' labels."""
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
    return scores


def weight_diagnostics(agent: AgentProcess, union: Trajectories, preferred: np.ndarray, seed_index: int = 0) -> dict:
    """Seed ``seed_index``'s weights on its D_U view ``union`` scored against ``preferred``, the
    hidden label of each of the view's trajectories (``pool.preferred[split.union]``: the view keeps
    that order); {} for an agent without ``training_weights``."""
    if not agent.info.get("training_weights"):
        return {}
    if len(preferred) != union.num_trajectories:
        raise ValueError(f"{len(preferred)} labels for a view of {union.num_trajectories} trajectories")
    chosen = np.unique(np.linspace(0, union.num_trajectories - 1, min(MAX_TRAJECTORIES, union.num_trajectories)))
    chosen = chosen.round().astype(np.int64)
    sample = union.subset(chosen)
    reply = agent.training_weights(sample, seed_index)
    return weight_scores(reply["weights"], np.repeat(preferred[chosen], sample.lengths), reply.get("energies"))
