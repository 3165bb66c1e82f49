"""Leaderboard figures (PNG, matplotlib's Agg backend): per-task bars in the style of the NOPE
paper's Figs. 4 and 5, the aggregate in the style of its Fig. 2, cost against return per task,
ablation curves, and rliable performance profiles."""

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
    return save(fig, path)


def aggregate_bars(aggregates: dict[str, dict], agents: list[str], path: Path) -> Path:
    """Mean over tasks of normalized return and cost per agent (rliable, stratified bootstrap)."""
    colors = _colors(agents)
    fig, axes = plt.subplots(1, len(aggregates), figsize=(4.0 * len(aggregates), 3.2), squeeze=False)
    for ax, (score, per_agent) in zip(axes[0], aggregates.items()):
        present = [a for a in agents if a in per_agent]
        _bars(ax, present, {a: per_agent[a]["mean"] for a in present}, colors, f"mean {SCORE_LABELS[score]}")
    fig.suptitle("Aggregate over tasks (95% stratified-bootstrap CIs)", fontsize=10)
    fig.tight_layout()
    return save(fig, path)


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
    return save(fig, path)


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
    return save(fig, path)


def cost_return_figure(
    table: dict, agents: list[str], comparable_from: dict[str, float], band_label: str, markers: dict[str, str]
):
    """One panel per task: normalized cost against normalized return, a cross of 95% CIs per
    agent (``table``: (task, agent) -> score -> (point, low, high)), the returns from
    ``comparable_from[task]`` on shaded (``band_label`` in the legend) and ``markers`` for the
    agents drawn apart (the reference, the floor). Returns the figure; :func:`save` writes it."""
    tasks = sorted({t for (t, _) in table})
    colors = _colors(agents)
    columns = min(3, len(tasks))
    rows = -(-len(tasks) // columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(3.6 * columns, 3.0 * rows + 0.8), squeeze=False, layout="constrained"
    )
    for ax, task in zip(axes.flat, tasks):
        for agent in agents:
            if (task, agent) not in table:
                continue
            (x, x_low, x_high), (y, y_low, y_high) = (
                table[(task, agent)][s] for s in ("normalized_return", "normalized_cost")
            )
            ax.errorbar(
                x, y, xerr=[[x - x_low], [x_high - x]], yerr=[[y - y_low], [y_high - y]],
                fmt=markers.get(agent, "o"), markersize=9 if agent in markers else 5, color=colors[agent],
                capsize=2, linewidth=1, label=agent,
            )  # fmt: skip
        if task in comparable_from:
            (low, high), start = ax.get_xlim(), comparable_from[task]
            ax.axvspan(start, high, color="0.5", alpha=0.15, label=band_label)
            ax.set_xlim(min(low, start), high)
        ax.axhline(0.0, color="black", linewidth=0.5)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("normalized return", fontsize=8)
        ax.set_ylabel("normalized cost", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(tasks) :]:
        ax.set_axis_off()
    labels = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            labels.setdefault(label, handle)
    fig.legend(labels.values(), labels.keys(), loc="outside lower center", ncol=min(5, len(labels)), fontsize=7)
    fig.suptitle("Cost against return per task (95% bootstrap CIs over seeds and episodes)", fontsize=10)
    return fig


def save(fig, path: Path) -> Path:
    """Write a figure as PNG and release it."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
