"""Leaderboard figures (PNG, matplotlib's Agg backend): per-task bars in the style of the NOPE
paper's Figs. 4 and 5, the aggregate in the style of its Fig. 2, ablation curves, and rliable
performance profiles."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SCORE_LABELS = {
    "normalized_return": "normalized return",
    "normalized_cost": "normalized cost",
    "normalized_cvar20_cost": "normalized CVaR20 cost",
}


def _colors(agents: list[str]) -> dict[str, tuple]:
    palette = plt.get_cmap("tab10")
    return {agent: palette(i % 10) for i, agent in enumerate(agents)}


def _bars(ax, agents, intervals, colors, title):
    points = np.array([intervals[a][0] for a in agents])
    errors = np.array([[intervals[a][0] - intervals[a][1], intervals[a][2] - intervals[a][0]] for a in agents]).T
    ax.bar(range(len(agents)), points, yerr=errors, color=[colors[a] for a in agents], capsize=3)
    ax.set_xticks(range(len(agents)), agents, rotation=30, ha="right", fontsize=8)
    ax.axhline(0.0, color="black", linewidth=0.6)
    ax.set_title(title, fontsize=9)


def task_bars(table: dict, agents: list[str], path: Path) -> Path:
    """One column per task, rows: normalized return, cost, CVaR20 cost; bars with 95% CIs.
    ``table``: (task, agent) -> score -> (point, low, high)."""
    tasks = sorted({t for (t, _) in table})
    scores = list(SCORE_LABELS)
    colors = _colors(agents)
    fig, axes = plt.subplots(
        len(scores), len(tasks), figsize=(max(5.0, 3.0 * len(tasks)), 2.6 * len(scores)), squeeze=False
    )
    for j, task in enumerate(tasks):
        present = [a for a in agents if (task, a) in table]
        for i, score in enumerate(scores):
            _bars(
                axes[i, j],
                present,
                {a: table[(task, a)][score] for a in present},
                colors,
                f"{task}\n{SCORE_LABELS[score]}" if i == 0 else SCORE_LABELS[score],
            )
    fig.suptitle("Per task (95% bootstrap CIs over seeds and episodes)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def aggregate_bars(aggregates: dict[str, dict], agents: list[str], path: Path) -> Path:
    """Mean over tasks of normalized return and cost per agent (rliable, stratified bootstrap)."""
    colors = _colors(agents)
    fig, axes = plt.subplots(1, len(aggregates), figsize=(4.0 * len(aggregates), 3.2), squeeze=False)
    for ax, (score, per_agent) in zip(axes[0], aggregates.items()):
        present = [a for a in agents if a in per_agent]
        _bars(ax, present, {a: per_agent[a]["mean"] for a in present}, colors, f"mean {SCORE_LABELS[score]}")
    fig.suptitle("Aggregate over tasks (95% stratified-bootstrap CIs)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def ablation_plot(name: str, curves: dict, agents: list[str], path: Path) -> Path:
    """Normalized return and cost against the ablated value, per task and (over two or more tasks) aggregated."""
    panels = sorted({task for (task, _) in curves}, key=lambda t: (t != "aggregate", t))
    colors = _colors(agents)
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 5.2), squeeze=False)
    for j, panel in enumerate(panels):
        for i, score in enumerate(("normalized_return", "normalized_cost")):
            ax = axes[i, j]
            for agent in agents:
                if (panel, agent) not in curves:
                    continue
                points = curves[(panel, agent)]
                x = [value for value, _ in points]
                y = np.array([stats[score] for _, stats in points])
                ax.plot(x, y[:, 0], marker="o", color=colors[agent], label=agent)
                ax.fill_between(x, y[:, 1], y[:, 2], color=colors[agent], alpha=0.2)
            ax.set_title(f"{panel}: {SCORE_LABELS[score]}", fontsize=9)
            ax.set_xlabel(name, fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def performance_profiles(scores: dict[str, np.ndarray], agents: list[str], path: Path, reps: int = 1000) -> Path:
    """rliable performance profiles: the fraction of runs scoring above each threshold."""
    from rliable import library as rly

    thresholds = np.linspace(min(s.min() for s in scores.values()), max(s.max() for s in scores.values()), 81)
    np.random.seed(0)  # rliable's bootstrap uses numpy's global state
    profiles, cis = rly.create_performance_profile(scores, thresholds, reps=reps)
    colors = _colors(agents)
    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    for agent in agents:
        if agent in profiles:
            ax.plot(thresholds, profiles[agent], color=colors[agent], label=agent)
            ax.fill_between(thresholds, cis[agent][0], cis[agent][1], color=colors[agent], alpha=0.2)
    ax.set_xlabel("normalized return threshold tau")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
