"""Harness-side diagnostics of preference-learning agents: they read the hidden labels of the
pool, so they run after training and nothing here is ever given to an agent.

:func:`segment_energy_auc` asks the question NOPE's mechanism rests on (Section IV-B): does the
learned Q give the union segments of preferred trajectories higher segment energies
R_i = sum_h gamma^h Q(s_ih, a_ih) (eq. 7) than those of non-preferred trajectories? It answers
with the area under the ROC curve of the energies against the labels (0.5: no signal).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.stats import rankdata

from safeneg_bench.data.pool import TrajectoryPool
from safeneg_bench.data.splits import Split
from safeneg_bench.data.views import for_agent


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """P[score of a positive > score of a negative] (ties count one half): Mann-Whitney U."""
    labels = np.asarray(labels, dtype=bool)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    if n_pos == 0 or n_neg == 0:
        raise ValueError("AUC needs both labels present")
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def segment_energy_auc(
    q_values: Callable[[np.ndarray, np.ndarray], np.ndarray],
    pool: TrajectoryPool,
    split: Split,
    horizon: int = 10,
    gamma: float = 0.99,
) -> dict[str, float]:
    """AUC of Q segment energies on D_U against the hidden preferred labels.

    ``q_values(observations[N, obs_dim], actions[N, act_dim]) -> [N]`` is the agent's critic.
    Every union trajectory is cut into consecutive segments of ``horizon`` steps (the last one
    shorter, summed over its valid steps as in eq. 9). Also reports the AUC of each trajectory's
    mean per-step Q, a coarser view of the same ranking."""
    union = for_agent(pool, split).union
    labels = pool.preferred[split.union]  # view trajectories follow split.union's order
    q = np.concatenate(
        [
            q_values(union.observations[i : i + 65536], union.actions[i : i + 65536])
            for i in range(0, union.num_steps, 65536)
        ]
    ).astype(np.float64)
    energies, segment_labels, trajectory_means = [], [], []
    for start, length, label in zip(union.starts, union.lengths, labels):
        q_traj = q[start : start + length]
        trajectory_means.append(q_traj.mean())
        for offset in range(0, length, horizon):
            chunk = q_traj[offset : offset + horizon]
            energies.append(float(np.sum(gamma ** np.arange(len(chunk)) * chunk)))
            segment_labels.append(label)
    return {
        "segment_auc": auc(np.asarray(energies), np.asarray(segment_labels)),
        "trajectory_auc": auc(np.asarray(trajectory_means), labels),
        "n_segments": float(len(energies)),
        "n_preferred_trajectories": float(labels.sum()),
        "n_union_trajectories": float(len(labels)),
    }
