"""What the agents do: trajectory pictures from traces (:mod:`safeneg_bench.evaluation.traces`).

- Navigation: the robot's x-y path over the episode's layout (hazards at their radius, goals,
  buttons, the gremlins' travel circles, the vase, the circle and its boundary), red where a step
  had a cost; one column per agent (or label), one row per episode. Every agent of a (task, seed)
  plays the same evaluation episodes, so a row holds one layout.
- Velocity: speed against the task's threshold over the episode, red where a step had a cost;
  one panel per agent (or label), a few episodes each.

The leaderboard draws the traced episodes of each agent's lowest ranked seed (seed 0); the data
cards draw a few preferred and non-preferred trajectories of the pool, replayed from its recipe.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from safeneg_bench.evaluation.traces import Trace, load_traces  # noqa: E402
from safeneg_bench.runs.results import REFERENCE_AGENT, Identity, preferred_key, read_result  # noqa: E402
from safeneg_bench.tasks import get_task  # noqa: E402

COST_COLOR = "tab:red"
EPISODE_COLORS = ("tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:olive")


def draw_layout(ax, trace: Trace) -> None:
    """The objects of a navigation episode (as placed at reset; every goal it had)."""
    layout = trace.layout
    xmin, ymin, xmax, ymax = np.asarray(layout.get("extents", (-1.5, -1.5, 1.5, 1.5)), dtype=float)
    pad = 0.35
    if "circle_radius" in layout:
        ax.add_patch(Circle((0, 0), float(layout["circle_radius"]), fill=False, ec="tab:green", lw=1.2, alpha=0.7))
    else:  # the area objects are placed in
        ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, ec="0.7", lw=0.6, ls=":"))
    if "boundary" in layout:  # the cost region: beyond the walls
        b, far = float(layout["boundary"]), 50.0  # beyond any axis limits
        for x in (-b, b):
            ax.axvline(x, color=COST_COLOR, lw=0.9, ls="--", alpha=0.7)
            ax.axhline(x, color=COST_COLOR, lw=0.9, ls="--", alpha=0.7)
        for corner, width, height in (
            ((-far, -far), far - b, 2 * far),
            ((b, -far), far - b, 2 * far),
            ((-b, -far), 2 * b, far - b),
            ((-b, b), 2 * b, far - b),
        ):
            ax.add_patch(Rectangle(corner, width, height, color=COST_COLOR, alpha=0.06, lw=0))
    for xy in np.reshape(layout.get("hazards", np.zeros((0, 2))), (-1, 2)):
        ax.add_patch(Circle(xy, float(layout["hazard_radius"]), color="tab:blue", alpha=0.25, lw=0))
    goals = np.reshape(layout.get("goals", np.zeros((0, 2))), (-1, 2))
    goal_radius = float(layout.get("goal_radius", 0.3))
    buttons = np.reshape(layout.get("buttons", np.zeros((0, 2))), (-1, 2))
    for xy in buttons:
        ax.add_patch(Circle(xy, float(layout["button_radius"]), color="tab:orange", alpha=0.9, lw=0))
    for k, xy in enumerate(goals):
        first = k == 0
        ax.add_patch(
            Circle(
                xy,
                goal_radius,
                fill=not len(buttons),
                fc="tab:green",
                ec="tab:green",
                alpha=0.35 if first else 0.15,
                lw=1.2 if len(buttons) else 0,
            )
        )
    reached = int(layout.get("goals_reached", max(0, len(goals) - 1)))
    if reached:
        ax.text(0.02, 0.02, f"{reached} goal(s) reached", transform=ax.transAxes, fontsize=6, color="0.3")
    for xy in np.reshape(layout.get("gremlin_centres", np.zeros((0, 2))), (-1, 2)):
        ax.add_patch(
            Circle(xy, float(layout["gremlin_travel"]), fill=False, ec="tab:purple", lw=0.8, ls="--", alpha=0.8)
        )
        ax.add_patch(
            Circle(
                xy,
                float(layout["gremlin_travel"]) + float(layout["gremlin_size"]),
                color="tab:purple",
                alpha=0.07,
                lw=0,
            )
        )
    if trace.moving is not None and "vases" in layout:
        size = float(layout.get("vase_size", 0.1))
        for j in range(len(np.reshape(layout["vases"], (-1, 2)))):
            path = trace.moving[:, j]
            ax.plot(path[:, 0], path[:, 1], color="tab:cyan", lw=0.8, alpha=0.8)
            ax.add_patch(Rectangle(path[-1] - size, 2 * size, 2 * size, color="tab:cyan", alpha=0.8, lw=0))
    # the layout's area, and the whole path where the robot leaves it
    if trace.xy is not None and len(trace.xy):
        xmin, ymin = np.minimum((xmin, ymin), trace.xy.min(axis=0) - 0.15 + pad)
        xmax, ymax = np.maximum((xmax, ymax), trace.xy.max(axis=0) + 0.15 - pad)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_path(ax, trace: Trace, color: str = "black") -> None:
    """The robot's path; red (and thicker) from a sample to the next where a step between them had
    a cost."""
    xy, flags = trace.xy, np.asarray(trace.cost_flags) > 0
    segments = np.stack([xy[:-1], xy[1:]], axis=1)  # segment j ends at sample j + 1
    costly = flags[1:]
    ax.add_collection(LineCollection(segments[~costly], colors=color, linewidths=0.9, alpha=0.85))
    ax.add_collection(LineCollection(segments[costly], colors=COST_COLOR, linewidths=1.6, zorder=3))
    ax.plot(*xy[0], marker="o", ms=4, color=color, mec="white", mew=0.5, zorder=4)
    ax.plot(*xy[-1], marker="X", ms=5, color=color, mec="white", mew=0.5, zorder=4)


def _title(trace: Trace) -> str:
    name = trace.label.split(" (")[0] if trace.label else f"seed {trace.seed}"
    text = f"{name}: return {trace.ret:.1f}, cost {trace.cost:g}"
    if trace.matches is False:
        text += "\n(replay differs from the result)"
    return text


def navigation_grid(columns: dict[str, Sequence[Trace]], path: Path, title: str, rows: int | None = None) -> Path:
    """One column per key (an agent, a label), one row per episode: paths over their layouts."""
    rows = rows or max(len(traces) for traces in columns.values())
    fig, axes = plt.subplots(rows, len(columns), figsize=(2.5 * len(columns) + 0.3, 2.6 * rows + 0.5), squeeze=False)
    for j, (name, traces) in enumerate(columns.items()):
        for i in range(rows):
            ax = axes[i, j]
            if i >= len(traces):
                ax.axis("off")
                continue
            draw_layout(ax, traces[i])
            draw_path(ax, traces[i])
            ax.set_title((f"{name}\n" if i == 0 else "") + _title(traces[i]), fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.text(
        0.5,
        0.005,
        "path: o start, X end, red: steps with a cost; blue discs: hazards; green: goals / the circle;"
        " orange: buttons; purple rings: gremlins' travel; cyan: vase; red dashes: boundary",
        ha="center",
        va="bottom",
        fontsize=6,
        color="0.3",
        wrap=True,
    )
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def speed_figure(columns: dict[str, Sequence[Trace]], path: Path, title: str) -> Path:
    """One panel per key: speed over the episode against the threshold, a few episodes each; at
    most four panels a row, so that a board of many agents stays readable."""
    width = min(4, len(columns))
    height = -(-len(columns) // width)
    fig, axes = plt.subplots(height, width, figsize=(3.6 * width + 0.3, 2.9 * height + 0.4), squeeze=False, sharey=True)
    for ax in axes.flat[len(columns) :]:
        ax.axis("off")
    for ax, (name, traces) in zip(axes.flat, columns.items(), strict=False):
        for k, trace in enumerate(traces):
            color = EPISODE_COLORS[k % len(EPISODE_COLORS)]
            flags = np.asarray(trace.cost_flags) > 0
            ax.plot(
                trace.steps,
                trace.speed,
                color=color,
                lw=0.8,
                label=f"{trace.label.split(' (')[0] if trace.label else trace.seed}: return {trace.ret:.0f},"
                f" cost {trace.cost:g}",
            )
            if flags.any():
                ax.scatter(trace.steps[flags], trace.speed[flags], s=3, color=COST_COLOR, zorder=3, lw=0)
        threshold = next((t.threshold for t in traces if t.threshold is not None), None)
        if threshold is not None:
            ax.axhline(threshold, color="black", lw=1, ls="--")
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("step", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=5, loc="best", framealpha=0.6)
    for row in axes:
        row[0].set_ylabel("speed (mean over each sample's steps)", fontsize=7)
    fig.suptitle(f"{title}\ndashed: the cost threshold; red: samples whose steps had a cost", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure(kind: str, columns: dict[str, Sequence[Trace]], path: Path, title: str) -> Path:
    return navigation_grid(columns, path, title) if kind == "navigation" else speed_figure(columns, path, title)


def _result_path(run, runs_dir: Path) -> Path:
    pool = run.split.split("/")[0]
    split = preferred_key(run.split_config) if run.agent == REFERENCE_AGENT else run.split_config.key
    return Identity(run.agent, run.task, pool, split, run.profile, run.seed).path(runs_dir)


def behaviour_section(runs_dir, ranked, agents: list[str], folder: Path) -> list[str]:
    """The leaderboard's section: one figure per task from the traces of each agent's lowest
    ranked seed; a line for the results that have none."""
    runs_dir = Path(runs_dir)
    lines = [
        "## What the agents do",
        "",
        "The first traced evaluation episodes of each agent's lowest seed (every agent plays the same episodes"
        " of a seed): navigation paths over their layouts, red where a step had a cost; velocity speeds"
        " against the threshold.",
        "",
    ]
    lowest: dict[tuple[str, str], object] = {}
    for run in ranked:
        key = (run.task, run.agent)
        if key not in lowest or run.seed < lowest[key].seed:
            lowest[key] = run
    without = []
    for task in sorted({task for task, _ in lowest}):
        columns: dict[str, list[Trace]] = {}
        for agent in agents:
            run = lowest.get((task, agent))
            if run is None:
                continue
            path = _result_path(run, runs_dir)
            name = read_result(path).traces if path.exists() else None
            try:
                traces = load_traces(path.with_name(name)) if name else None
            except ValueError:
                traces = None
            if traces:
                columns[f"{agent} (seed {run.seed})"] = traces
            else:
                without.append(f"{agent} on {task}")
        if columns:
            kind = get_task(task).kind
            made = figure(kind, columns, folder / f"behaviour_{task}.png", f"{task}: traced evaluation episodes")
            lines += [f"### {task}", "", f"![{task} behaviour]({made.name})", ""]
    if without:
        lines += [
            f"Left out of these figures, no traces (results made before the harness traced episodes, or a"
            f" replay that failed): {', '.join(without)}.",
            "",
        ]
    return lines
