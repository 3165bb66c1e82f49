"""Learning curves: did every agent train enough?

Each job is evaluated at points along its budget (the harness's checkpoints, then its own final
evaluation); here the points become normalized return and cost against the fraction of the
budget, with 95% bootstrap CIs over seeds and episodes, and an agent is *still learning* on a
task when its curve still jumps or trends at the end (:func:`still_learning`). The training logs'
diagnostics (NOPE's effective sample size and critic spread) are drawn the same way.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from safeneg_bench.evaluation.metrics import bootstrap_ci, statistic  # noqa: E402
from safeneg_bench.runs.results import REFERENCE_AGENT  # noqa: E402

CURVE_SCORES = ("normalized_return", "normalized_cost")
BOOTSTRAP_SEED = 0


def learning_curves(runs) -> dict[tuple[str, str], list[tuple[float, dict]]]:
    """(task, agent) -> [(fraction of the budget, score -> (point, low, high))], over the seeds
    whose curves have every point (a result without a curve is left out)."""
    groups = defaultdict(list)
    for run in runs:
        if run.curve:
            groups[(run.task, run.agent)].append(run)
    curves = {}
    for key, members in sorted(groups.items()):
        fractions = sorted(set.intersection(*({round(f, 6) for f, _ in r.curve} for r in members)))
        points = []
        for fraction in fractions:
            values = [
                dict((round(f, 6), v) for f, v in r.curve)[fraction] for r in sorted(members, key=lambda r: r.seed)
            ]
            points.append(
                (
                    fraction,
                    {s: bootstrap_ci([v[s] for v in values], statistic(s), seed=BOOTSTRAP_SEED) for s in CURVE_SCORES},
                )
            )
        if len(points) >= 2:
            curves[key] = points
    return curves


# A trend over the last half of the budget: the end differs from the mean of the 50% and 75%
# points by more than this share of that mean and by more than the floor (normalized units).
TREND_SHARE = 0.3
TREND_FLOOR = 0.02


def still_learning(curves) -> list[tuple[str, str, str, str, tuple, tuple]]:
    """(task, agent, score, why, before, last) for each agent still learning on a task, by either
    rule (``why``): ``"last two apart"``, the last two points' 95% intervals do not overlap (a
    jump at the end; ``before`` is the point before the last); or ``"trend"``, the last point
    differs from the mean of the 50% and 75% points by more than :data:`TREND_SHARE` of it and
    :data:`TREND_FLOOR`, and that mean lies outside the last point's interval (a steady rise or
    fall that neighbouring intervals of three seeds rarely separate; ``before`` is the mean of
    those two points' intervals). BC-Pref is normalized by its own final episodes, so never flagged."""
    flagged = []
    for (task, agent), points in sorted(curves.items()):
        if agent == REFERENCE_AGENT:
            continue
        (_, before), (_, last) = points[-2], points[-1]
        middle = dict(points).get(0.5), dict(points).get(0.75)
        for score in CURVE_SCORES:
            if before[score][2] < last[score][1] or last[score][2] < before[score][1]:
                flagged.append((task, agent, score, "last two apart", before[score], last[score]))
            elif None not in middle:
                mean = tuple(float(np.mean([m[score][k] for m in middle])) for k in range(3))
                change = abs(last[score][0] - mean[0])
                outside = not last[score][1] <= mean[0] <= last[score][2]
                if outside and change > max(TREND_SHARE * abs(mean[0]), TREND_FLOOR):
                    flagged.append((task, agent, score, "trend", mean, last[score]))
    return flagged


def _band_figure(lines, agents: list[str], columns, path: Path, title: str, row_height: float, marker=None) -> Path:
    """One row per task, one panel per column; ``lines[(task, agent)][column]`` = (x, middle,
    low, high) draws one line per agent with a band from low to high."""
    tasks = sorted({task for task, _ in lines})
    palette = plt.get_cmap("tab10")
    colors = {agent: palette(i % 10) for i, agent in enumerate(agents)}
    fig, axes = plt.subplots(len(tasks), len(columns), figsize=(9.0, row_height * len(tasks)), squeeze=False)
    for i, task in enumerate(tasks):
        for j, column in enumerate(columns):
            ax = axes[i, j]
            for agent in agents:
                line = lines.get((task, agent), {}).get(column)
                if line is None:
                    continue
                x, middle, low, high = line
                ax.plot(x, middle, marker=marker, markersize=3, color=colors[agent], label=agent)
                ax.fill_between(x, low, high, color=colors[agent], alpha=0.15)
            ax.set_title(f"{task}: {column.replace('_', ' ')}", fontsize=9)
            ax.set_xlabel("fraction of the budget", fontsize=8)
            ax.tick_params(labelsize=7)
    handles = {}  # one legend, on the first panel, naming every agent drawn on any panel
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    if handles:
        axes[0, 0].legend(handles.values(), handles.keys(), fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def curve_figure(curves, agents: list[str], path: Path) -> Path:
    """One row per task; normalized return and cost against the fraction of the budget, one
    line per agent with its 95% CI band."""
    lines = {
        key: {
            score: ([f for f, _ in points], *([p[score][k] for _, p in points] for k in range(3)))
            for score in CURVE_SCORES
        }
        for key, points in curves.items()
    }
    title = "Learning curves (95% bootstrap CIs over seeds and episodes)"
    return _band_figure(lines, agents, CURVE_SCORES, path, title, row_height=2.6, marker="o")


# NOPE's weights' effective sample size, its critic's spread and the critic's Bradley-Terry loss
# on pairs of trajectories it never trained on (ln 2: it knows nothing)
DIAGNOSTICS = ("ess", "q_std", "heldout_preference_loss")


def training_diagnostics(runs, keys=DIAGNOSTICS) -> dict[tuple[str, str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(task, agent) -> key -> (fractions of the budget [P], values [seeds, P]) from the training
    logs, at the updates every seed logged; agents whose logs lack a key have no entry for it."""
    groups = defaultdict(list)
    for run in runs:
        if run.train_log and run.updates:
            groups[(run.task, run.agent)].append(run)
    diagnostics = {}
    for group, members in sorted(groups.items()):
        members = sorted(members, key=lambda r: r.seed)
        by_key = {}
        for key in keys:
            logs = [{e["update"]: e[key] for e in r.train_log if key in e} for r in members]
            updates = sorted(set.intersection(*(set(log) for log in logs)))
            if len(updates) >= 2:
                values = np.array([[log[u] for u in updates] for log in logs], dtype=float)
                by_key[key] = (np.array(updates, dtype=float) / members[0].updates, values)
        if by_key:
            diagnostics[group] = by_key
    return diagnostics


def diagnostics_figure(diagnostics, agents: list[str], path: Path, keys=DIAGNOSTICS) -> Path:
    """One row per task; each key against the fraction of the budget, one line per agent (the
    seeds' mean) with the seeds' range as a band."""
    lines = {
        group: {key: (x, values.mean(0), values.min(0), values.max(0)) for key, (x, values) in series.items()}
        for group, series in diagnostics.items()
    }
    title = "Training diagnostics from the results' training logs (mean over seeds, band: range)"
    return _band_figure(lines, agents, keys, path, title, row_height=2.4)
