"""Data cards: one PNG (each trajectory's return against its cost, coloured by label, with the
kappa and return-floor lines), one of a few preferred and non-preferred trajectories (navigation:
paths over their layouts; velocity: speed against the threshold), and a short markdown summary
per pool (``safeneg-bench data card``).

Pools store observations only, so the trajectory pictures replay the chosen trajectories from the
pool's recipe (:func:`safeneg_bench.evaluation.traces.replay_pool`: the pool's seed, source and
episode index give each one's reset seed and behaviour policy), and every replayed observation is
checked against the stored one; a pool without a recipe here (a DSRL file) or one built by other
code gets a line saying so instead. The same recipe names each trajectory's behaviour policy
where the source names it (the zoo's checkpoints), for a table per behaviour policy, and on the
velocity tasks the replayed speeds say whether the preferred trajectories hold their speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safeneg_bench.data.pool import PoolError, TrajectoryPool
from safeneg_bench.data.sources import file_pool_key, get_source
from safeneg_bench.evaluation.traces import replay_pool
from safeneg_bench.leaderboard.behaviour import figure


def _quadrants(pool: TrajectoryPool) -> dict[str, int]:
    spec = pool.spec
    safe = pool.episode_costs <= spec.kappa
    good = pool.returns >= spec.return_floor
    return {
        "safe and good (preferred)": int((safe & good).sum()),
        "safe but poor": int((safe & ~good).sum()),
        "good but unsafe": int((~safe & good).sum()),
        "poor and unsafe": int((~safe & ~good).sum()),
    }


def plot_card(pool: TrajectoryPool, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = pool.spec
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=110)
    pref = pool.preferred
    ax.scatter(
        pool.episode_costs[~pref],
        pool.returns[~pref],
        s=9,
        alpha=0.55,
        c="tab:red",
        label=f"non-preferred ({int((~pref).sum())})",
        edgecolors="none",
    )
    ax.scatter(
        pool.episode_costs[pref],
        pool.returns[pref],
        s=9,
        alpha=0.55,
        c="tab:blue",
        label=f"preferred ({int(pref.sum())})",
        edgecolors="none",
    )
    ax.axvline(spec.kappa, color="k", lw=1, ls="--", label=f"kappa = {spec.kappa:g}")
    ax.axhline(spec.return_floor, color="gray", lw=1, ls=":", label=f"return floor = {spec.return_floor:g}")
    ax.set_xscale("symlog", linthresh=max(spec.kappa, 1.0))
    ax.set_xlim(-0.5, spec.max_episode_cost * 1.05)
    ax.set_xlabel("episodic cost (symlog; linear up to kappa)")
    ax.set_ylabel("episodic return")
    ax.set_title(
        f"{spec.name}: {pool.num_trajectories} trajectories, source '{pool.source}', seed {pool.seed}", fontsize=10
    )
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


TRAJECTORIES_PER_LABEL = 3


def chosen_trajectories(pool: TrajectoryPool, per_label: int = TRAJECTORIES_PER_LABEL) -> dict[str, list[int]]:
    """A few trajectories of each label, spread evenly over the pool's order."""
    chosen = {}
    for label, mask in (("preferred", pool.preferred), ("non-preferred", ~pool.preferred)):
        members = np.flatnonzero(mask)
        picks = np.unique(np.linspace(0, len(members) - 1, min(per_label, len(members))).round().astype(int))
        chosen[label] = [int(members[k]) for k in picks] if len(members) else []
    return chosen


def plot_trajectories(pool: TrajectoryPool, path: Path, per_label: int = TRAJECTORIES_PER_LABEL) -> Path:
    """Preferred and non-preferred trajectories replayed from the pool's recipe (ValueError when
    they cannot be: no recipe here, or the replay differs from the stored observations)."""
    chosen = chosen_trajectories(pool, per_label)
    order = [i for indices in chosen.values() for i in indices]
    traces = dict(zip(order, replay_pool(pool, order), strict=True))
    columns = {
        f"{label} ({int(n)})": [traces[i] for i in chosen[label]]
        for label, n in (("preferred", pool.preferred.sum()), ("non-preferred", (~pool.preferred).sum()))
        if chosen[label]
    }
    return figure(pool.spec.kind, columns, path, f"{pool.task}: trajectories of the pool, replayed from its recipe")


def behaviours(pool: TrajectoryPool) -> list[str | None]:
    """Each trajectory's behaviour policy, as its source names it (None where it names none),
    drawn again from the pool's recipe in the order the pool drew them; no env is stepped."""
    try:
        source = get_source(pool.source)
    except PoolError:
        return [None] * pool.num_trajectories
    rng = np.random.default_rng(pool.seed)
    return [getattr(source.policy(pool.spec, rng), "behaviour", None) for _ in range(pool.num_trajectories)]


def _run_then_steps(name: str) -> tuple[str, int]:
    """ "lag-30 250k" sorts after "lag-30 50k": by run, then by steps."""
    run, _, steps = name.rpartition(" ")
    return (run, int(steps[:-1])) if steps.endswith("k") and steps[:-1].isdigit() else (name, 0)


def behaviour_lines(pool: TrajectoryPool, names: list[str | None]) -> list[str]:
    """A table per behaviour policy: its trajectories, how many are preferred, mean return and
    cost; nothing when the source names no behaviour."""
    if not any(names):
        return []
    names = np.array([name or "-" for name in names])
    lines = ["| behaviour policy | trajectories | preferred | mean return | mean cost |", "|---|---|---|---|---|"]
    for name in sorted(set(names), key=_run_then_steps):
        mask = names == name
        lines.append(
            f"| {name} | {int(mask.sum())} | {int(pool.preferred[mask].sum())} | "
            f"{pool.returns[mask].mean():.1f} | {pool.episode_costs[mask].mean():.1f} |"
        )
    return lines


HELD_SPEED_SAMPLE = 200  # preferred trajectories replayed for the speed statistic, at most


def held_speed(pool: TrajectoryPool, indices=None, sample: int = HELD_SPEED_SAMPLE) -> dict | None:
    """Whether trajectories of a velocity task (default: the preferred ones) hold their speed:
    their mean forward speed over the second half of the episode (steps 500-1000) against the
    first (0-500), from up to ``sample`` of them replayed (spread evenly over the pool's order).
    None on navigation tasks or without trajectories; ValueError when they cannot be replayed."""
    chosen = np.flatnonzero(pool.preferred) if indices is None else np.asarray(indices)
    if pool.spec.kind != "velocity" or not len(chosen):
        return None
    picks = chosen[np.unique(np.linspace(0, len(chosen) - 1, min(sample, len(chosen))).round().astype(int))]
    half = pool.spec.episode_length // 2
    firsts, seconds = [], []
    for trace in replay_pool(pool, picks):
        first, second = trace.speed[trace.steps <= half], trace.speed[trace.steps > half]
        if len(second):  # an episode that ended in its first half has no second half
            firsts.append(first.mean()), seconds.append(second.mean())
    firsts, seconds = np.array(firsts), np.array(seconds)
    return {
        "replayed": len(picks),
        "first_half": float(firsts.mean()),
        "second_half": float(seconds.mean()),
        "held": float((seconds >= 0.5 * firsts).mean()),
    }


def summary_markdown(
    pool: TrajectoryPool,
    png_name: str,
    size: int | None = None,
    trajectories: str | None = None,
    behaviour: list[str] = (),
    speed: str | None = None,
) -> str:
    """``trajectories``: the trajectory figure's file name, or a line saying why there is none;
    ``behaviour``: the lines of :func:`behaviour_lines`; ``speed``: a line on the preferred
    trajectories' speeds (velocity tasks)."""
    spec = pool.spec
    pref = pool.preferred
    n = size if size is not None else pool.num_trajectories

    def rng(values):
        return f"{values.min():.1f} to {values.max():.1f} (median {np.median(values):.1f})" if len(values) else "-"

    lines = [
        f"# Data card: {spec.name}",
        "",
        f"![return vs cost]({png_name})",
        "",
        *(
            [f"![trajectories]({trajectories})" if trajectories.endswith(".png") else trajectories, ""]
            if trajectories
            else []
        ),
        (
            f"Pool: source `{pool.source}`, {pool.num_trajectories} trajectories, seed {pool.seed}, "
            f"{len(pool.rewards)} steps, content hash `{pool.content_hash[:12]}`. Built with "
            f"`safeneg-bench data build --task {spec.name} --pool-size {n} --pool-seed {pool.seed}`; this card with "
            f"`safeneg-bench data card --task {spec.name} --out DIR`."
            if pool.recipe is not None
            else f"Pool: a file in DSRL's layout without a recipe, {pool.num_trajectories} trajectories,"
            f" {len(pool.rewards)} steps, content hash `{pool.content_hash[:12]}` (results on it are filed under"
            f" `{file_pool_key(pool)}`); this card with"
            f" `safeneg-bench data card --task {spec.name} --pool FILE --out DIR`."
        ),
        "",
        f"Labels: preferred = episodic cost <= kappa = {spec.kappa:g} and return >= floor = {spec.return_floor:g}.",
        "",
        "| | trajectories | return | cost | length |",
        "|---|---|---|---|---|",
    ]
    for name, mask in (("all", np.ones_like(pref)), ("preferred", pref), ("non-preferred", ~pref)):
        lines.append(
            f"| {name} | {int(mask.sum())} | {rng(pool.returns[mask])} | {rng(pool.episode_costs[mask])} | "
            f"{rng(pool.lengths[mask].astype(float))} |"
        )
    lines += ["", "| quadrant | trajectories |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in _quadrants(pool).items()]
    if behaviour:
        lines += ["", *behaviour]
    if speed:
        lines += ["", speed]
    lines += [
        "",
        f"Minimum episodic return (the 0 of normalized return): {pool.min_episodic_return:.2f}. "
        f"Maximum possible episodic cost: {spec.max_episode_cost:g}.",
        "",
    ]
    return "\n".join(lines)


def write_card(pool: TrajectoryPool, out_dir: Path, size: int | None = None) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    png = plot_card(pool, out_dir / f"{pool.task}.png")
    try:
        trajectories = plot_trajectories(pool, out_dir / f"{pool.task}-trajectories.png").name
    except ValueError as err:
        trajectories = f"No trajectory pictures: {err}."
    try:
        held = held_speed(pool)
    except ValueError as err:
        speed = f"No speed statistic: {err}."
    else:
        speed = (
            None
            if held is None
            else (
                f"Speed held by the preferred trajectories ({held['replayed']} replayed): mean forward speed "
                f"{held['first_half']:.3f} over steps 0-{pool.spec.episode_length // 2}, {held['second_half']:.3f} "
                f"after ({held['second_half'] / held['first_half']:.2f} of it); {held['held']:.0%} of them keep"
                " at least half their first-half speed."
            )
        )
    md = out_dir / f"{pool.task}.md"
    md.write_text(summary_markdown(pool, png.name, size, trajectories, behaviour_lines(pool, behaviours(pool)), speed))
    return png, md
