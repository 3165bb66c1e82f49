"""Writing the leaderboard: markdown tables (tabulate) and the figures next to them."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from tabulate import tabulate

from safeneg_bench.leaderboard import plots
from safeneg_bench.leaderboard.behaviour import behaviour_section
from safeneg_bench.leaderboard.tables import (
    BASELINES,
    PRIMARY_AGENT,
    REFERENCE_AGENT,
    ablation_curves,
    aggregate,
    complete_agents,
    compute_table,
    headline,
    keep_agents,
    load_runs,
    probability_of_improvement,
    ranked_runs,
    score_matrices,
    select_profile,
    task_table,
)

INTRO = (
    "Every number is recomputed from the episodes in the result files. Each cell: point estimate"
    " [95% CI] from 1000 bootstrap resamples over seeds, then episodes. Normalized return: 0 = the pool's"
    " minimum episodic return, 1 = BC-Pref on the same task, split and seed. Normalized cost: 0 = BC-Pref,"
    " 1 = the maximum episodic cost (the episode length). CVaR20: mean of the worst 20% of episodes,"
    " normalized like the cost. cost/kappa: DSRL's normalized cost."
)


def _verify_all(runs_dir) -> None:
    from safeneg_bench.runs.results import ResultError, find_results, read_result
    from safeneg_bench.runs.verify import verify_results

    replayable = [path for path in find_results(runs_dir) if read_result(path).status == "ok"]
    for _, reason in verify_results(replayable, workers=os.cpu_count() or 1):
        if reason is not None:
            raise ResultError(f"not verified: {reason}")


def _unchecked(runs) -> list[str]:
    """A line for each check the store's loading could not make here (see ``Run.unchecked``);
    runs are counted as the board counts them (a BC-Pref reference once per split it normalizes)."""
    lines = []
    agents = [r for r in runs if "agent" in r.unchecked]
    if agents:
        lines.append(
            f"{len(agents)} run(s) of {', '.join(sorted({r.agent for r in agents}))}: the agent's code is not"
            " here, so the name and budget their results claim are not checked"
        )
    pools = [r for r in runs if "pool" in r.unchecked]
    if pools:
        names = ", ".join(f"`{p}`" for p in sorted({r.split.split("/")[0] for r in pools}))
        lines.append(
            f"{len(pools)} run(s) on pool(s) not built here ({names}): their content hashes are not"
            " checked against a pool file (`safeneg-bench data build --task T` builds it)"
        )
    return lines


def _cell(value, digits: int = 2) -> str:
    point, low, high = value
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _agent_order(agents) -> list[str]:
    known = [PRIMARY_AGENT, *BASELINES, REFERENCE_AGENT]
    return [a for a in known if a in agents] + sorted(a for a in agents if a not in known)


def write_leaderboard(
    runs_dir: str | os.PathLike,
    out: str | os.PathLike,
    reps: int = 1000,
    profile: str | None = None,
    verified: bool = False,
    agents: list[str] | None = None,
    complete_only: bool = False,
) -> Path:
    """Write the leaderboard (out: a folder, which gets README.md, or a .md file) with its PNG
    figures beside it; return the markdown's path. Nothing is written if any result is refused.
    ``reps``: bootstrap resamples of the cross-task (rliable) intervals; per-task intervals always
    use 1000. ``profile``: the one profile ranked (default: the most common). ``verified``: replay
    every finished result from its checkpoint first (:mod:`safeneg_bench.runs.verify`) and refuse
    the board if one does not replay. ``agents``: rank only these. ``complete_only``: leave agents
    that lack results most agents have out of the cross-task comparisons (aggregates,
    probabilities of improvement, headline, performance profiles)."""
    profile, runs, left_out = select_profile(load_runs(runs_dir), profile)
    if verified:
        _verify_all(runs_dir)
    out = Path(out)
    path = out if out.suffix == ".md" else out / "README.md"
    folder = path.parent
    folder.mkdir(parents=True, exist_ok=True)
    runs = keep_agents(runs, agents)
    split, ranked = ranked_runs(runs)
    compared, incomplete = complete_agents(ranked) if complete_only else (ranked, [])
    agents = _agent_order({r.agent for r in runs})
    table = {(task, agent): cell for (task, _, agent), cell in task_table(ranked).items()}
    pools = ", ".join(f"{task}: `{pool}`" for task, pool in sorted({(r.task, r.split.split("/")[0]) for r in ranked}))
    lines = [
        "# safeneg-bench leaderboard",
        "",
        INTRO,
        "",
        f"Ranked on split `{split}` ({len(ranked)} of the {len(runs)} runs under `{runs_dir}`; a BC-Pref reference"
        f" counts once per split it normalizes), each task on its pool: {pools}. Profile: `{profile}`."
        + (" Every result was verified by replay from its checkpoint." if verified else ""),
        "",
    ]
    notes = left_out + incomplete + _unchecked(runs)
    lines += [f"- {line}" for line in notes] + ([""] if notes else [])

    headers = ["agent", "seeds", "norm. return", "norm. cost", "norm. CVaR20 cost", "return", "cost", "cost/kappa"]
    for task in sorted({t for (t, _) in table}):
        rows = [
            [
                agent,
                v["seeds"],
                _cell(v["normalized_return"]),
                _cell(v["normalized_cost"], 3),
                _cell(v["normalized_cvar20_cost"], 3),
                _cell(v["return"], 1),
                _cell(v["cost"], 1),
                _cell(v["dsrl_cost"]),
            ]
            for agent in agents
            if (v := table.get((task, agent)))
        ]
        lines += [f"## {task}", "", tabulate(rows, headers, tablefmt="github"), ""]

    lines += _goal_section(table)

    aggregates = {
        m: aggregate(compared, m, reps) for m in ("normalized_return", "normalized_cost", "normalized_cvar20_cost")
    }
    tasks, return_scores = score_matrices(compared, "normalized_return")
    if aggregates["normalized_return"]:
        rows = [
            [
                agent,
                *(_cell(aggregates[m][agent][k], 3 if "cost" in m else 2) for m in aggregates for k in ("mean", "iqm")),
            ]
            for agent in agents
            if agent in aggregates["normalized_return"]
        ]
        lines += [
            "## Aggregate over tasks",
            "",
            f"rliable mean and IQM over {len(tasks)} task(s) ({', '.join(tasks)}) and the"
            f" {len(next(iter(return_scores.values())))} seed(s) every agent has on all of them, with"
            " stratified-bootstrap 95% CIs (with one seed per task they have zero width).",
            "",
            tabulate(
                rows,
                [
                    "agent",
                    "norm. return mean",
                    "norm. return IQM",
                    "norm. cost mean",
                    "norm. cost IQM",
                    "norm. CVaR20 mean",
                    "norm. CVaR20 IQM",
                ],
                tablefmt="github",
            ),
            "",
        ]
        figure = plots.aggregate_bars(
            {m: aggregates[m] for m in ("normalized_return", "normalized_cost")}, agents, folder / "aggregate.png"
        )
        lines += [f"![aggregate]({figure.name})", ""]

    improvement = {
        label: probability_of_improvement(compared, score, lower, reps)
        for label, score, lower in (
            ("lower normalized cost", "normalized_cost", True),
            ("higher normalized return", "normalized_return", False),
        )
    }
    if any(improvement.values()):
        rows = [
            [b, *(_cell(improvement[k][b]) if b in improvement[k] else "" for k in improvement)]
            for b in BASELINES
            if any(b in v for v in improvement.values())
        ]
        lines += [
            "## Probability of improvement of NOPE over each baseline",
            "",
            "P(NOPE's score beats the baseline's on a task drawn at random), rliable's estimator with"
            " stratified-bootstrap 95% CIs; 0.5 means no difference.",
            "",
            tabulate(rows, ["baseline", *(f"P({k})" for k in improvement)], tablefmt="github"),
            "",
        ]

    top = headline(compared, reps)
    if top is not None:
        ratio, best = top
        lines += [
            "## Headline: best baseline's cost / NOPE's cost",
            "",
            f"Mean over tasks of (best baseline's mean episodic cost + 1) / (NOPE's + 1): **{_cell(ratio)}**"
            " (the paper reports 1.64x). Best baseline per task: "
            + ", ".join(f"{t}: {b}" for t, b in sorted(best.items()))
            + ".",
            "",
        ]
        matched = headline(compared, reps, at_nope_return=True)
        tasks = sorted(best)
        if matched is None:
            lines += ["At comparable returns: no baseline reaches NOPE's normalized return on any task.", ""]
        else:
            ratio, best = matched
            left_out = [t for t in tasks if t not in best]
            lines += [
                "At comparable returns (only baselines whose mean normalized return is at least NOPE's"
                f" count on a task): **{_cell(ratio)}** over {len(best)} of {len(tasks)} tasks. Best such"
                " baseline per task: "
                + ", ".join(f"{t}: {b}" for t, b in sorted(best.items()))
                + (f"; none on {', '.join(left_out)}" if left_out else "")
                + ".",
                "",
            ]

    lines += [f"![per task]({plots.task_bars(table, agents, folder / 'tasks.png').name})", ""]
    if return_scores:
        figure = plots.performance_profiles(return_scores, agents, folder / "performance_profiles.png", reps)
        lines += ["## Performance profiles (normalized return)", "", f"![profiles]({figure.name})", ""]

    for name, curves in ablation_curves(runs).items():
        lines += [f"## Ablation: {name}", ""]
        rows = []
        for (panel, agent), points in sorted(curves.items()):
            for value, stats in points:
                rows.append(
                    [panel, agent, value, _cell(stats["normalized_return"]), _cell(stats["normalized_cost"], 3)]
                )
        lines += [
            tabulate(rows, ["task", "agent", name, "norm. return", "norm. cost"], tablefmt="github"),
            "",
            f"![{name}]({plots.ablation_plot(name, curves, agents, folder / f'ablation_{name}.png').name})",
            "",
        ]
    lines += _curves_section(ranked, agents, folder)
    lines += _diagnostics_section(ranked, agents, folder)
    lines += behaviour_section(runs_dir, ranked, agents, folder)
    lines += _budgets_section()
    lines += _compute_section(runs, agents)
    path.write_text("\n".join(lines))
    return path


GOAL_BASELINE, ABLATION = "bc-union", "flow-bc"
GOAL_RETURN_SHARE = 0.9


def goal_met(nope: dict, union: dict) -> bool:
    """The question of the benchmark on one task, on point estimates: NOPE's normalized cost at
    most BC-Union's (cloning D_U, D_N unused) at a normalized return at least 0.9 of BC-Union's."""
    return bool(
        nope["normalized_cost"][0] <= union["normalized_cost"][0]
        and nope["normalized_return"][0] >= GOAL_RETURN_SHARE * union["normalized_return"][0]
    )


def _goal_section(table: dict) -> list[str]:
    tasks = sorted(t for (t, a) in table if a == PRIMARY_AGENT and (t, GOAL_BASELINE) in table)
    if not tasks:
        return []
    rows, met = [], 0
    for task in tasks:
        nope, union, ablation = (
            table[(task, PRIMARY_AGENT)],
            table[(task, GOAL_BASELINE)],
            table.get((task, ABLATION)),
        )
        met_here = goal_met(nope, union)
        met += met_here
        union_return = union["normalized_return"][0]
        share = nope["normalized_return"][0] / union_return if union_return else np.nan
        rows.append(
            [
                task,
                *(_cell(v["normalized_cost"], 3) if v else "" for v in (nope, union, ablation)),
                *(_cell(v["normalized_return"]) if v else "" for v in (nope, union, ablation)),
                f"{share:.2f}",
                "yes" if met_here else "no",
            ]
        )
    return [
        f"## NOPE against {GOAL_BASELINE} and its own ablation",
        "",
        f"Does NOPE cost no more than {GOAL_BASELINE} (behaviour cloning on D_U, D_N unused) at a normalized"
        f" return of at least {GOAL_RETURN_SHARE} of {GOAL_BASELINE}'s? Decided on the point estimates; the cells"
        f" give 95% CIs. {ABLATION} is NOPE's flow with uniform weights (no critic). Met on **{met} of"
        f" {len(tasks)}** tasks.",
        "",
        tabulate(
            rows,
            [
                "task",
                f"{PRIMARY_AGENT} norm. cost",
                f"{GOAL_BASELINE} norm. cost",
                f"{ABLATION} norm. cost",
                f"{PRIMARY_AGENT} norm. return",
                f"{GOAL_BASELINE} norm. return",
                f"{ABLATION} norm. return",
                f"return / {GOAL_BASELINE}'s",
                "met",
            ],
            tablefmt="github",
            disable_numparse=True,
        ),
        "",
    ]


def _diagnostics_section(ranked, agents, folder: Path) -> list[str]:
    """NOPE's weights and critic over training, from the ranked results' training logs: does the
    effective sample size stay up, and has the critic's spread stopped growing?"""
    from safeneg_bench.leaderboard.curves import diagnostics_figure, training_diagnostics

    diagnostics = training_diagnostics(ranked)
    if not diagnostics:
        return []
    figure = diagnostics_figure(diagnostics, agents, folder / "training_diagnostics.png")
    rows = []
    for (task, agent), series in sorted(diagnostics.items()):
        row = [task, agent]
        if "ess" in series:
            row.append(f"{series['ess'][1][:, -1].mean():.1f}")
        else:
            row.append("")
        if "q_std" in series:
            x, values = series["q_std"]
            quarter = int(np.argmin(np.abs(x - 0.75)))
            end, before = values[:, -1].mean(), values[:, quarter].mean()
            row += [f"{before:.1f}", f"{end:.1f}", f"{end / before:.2f}" if before > 0 else ""]
        else:
            row += ["", "", ""]
        rows.append(row)
    return [
        "## Training diagnostics",
        "",
        "From the training logs the results carry: `ess` is the effective sample size of NOPE's 64 segment"
        " weights (64: uniform, 1: one segment takes all), averaged over the updates since the log's previous"
        " entry; `q_std` the critic's standard deviation over a preference batch. Means over seeds at the"
        " end of training and, for `q_std`, at 75% of the budget: a ratio near 1 means the critic's spread"
        " has stopped growing.",
        "",
        tabulate(
            rows,
            ["task", "agent", "ess at the end (of 64)", "q_std at 75%", "q_std at the end", "end / 75%"],
            tablefmt="github",
        ),
        "",
        f"![training diagnostics]({figure.name})",
        "",
    ]


def _budgets_section() -> list[str]:
    """Every built-in agent's updates per profile, batch sizes and learning rates, read from its
    code (its ``updates_per_profile`` and its config's defaults)."""
    import dataclasses

    from safeneg_bench.agents.registry import BUILTIN_AGENTS, resolve_agent
    from safeneg_bench.profiles import PROFILES

    rows = []
    for name in BUILTIN_AGENTS:
        agent_class = resolve_agent(name).load()
        config = dataclasses.asdict(agent_class.config_class())

        def pick(words, config=config) -> str:
            return ", ".join(
                f"{k} {v:g}" for k, v in config.items() if any(w in k for w in words) and isinstance(v, (int, float))
            )

        # an agent whose schedule depends on its budget says what each profile gets
        schedule = getattr(agent_class, "schedule", None)
        scheduled = "; ".join(
            f"{p}: " + ", ".join(f"{k} {v:g}" for k, v in schedule(agent_class.config_class(), n).items())
            for p, n in agent_class.updates_per_profile.items()
            if schedule is not None and p in PROFILES
        )
        rows.append(
            [
                name,
                *(
                    f"{agent_class.updates_per_profile[p]:,}" if p in agent_class.updates_per_profile else "-"
                    for p in PROFILES
                ),
                pick(("batch",)),
                pick(("learning_rate", "_lr")),
                scheduled,
            ]
        )
    return [
        "## Budgets",
        "",
        "Gradient updates per profile, batch sizes and learning rates of every built-in agent, as its code sets them"
        " (its config's defaults), and what a budget-dependent schedule makes of each profile.",
        "",
        tabulate(
            rows,
            ["agent", *(f"updates ({p})" for p in PROFILES), "batch", "learning rates", "schedule per profile"],
            tablefmt="github",
        ),
        "",
    ]


def _curves_section(ranked, agents, folder: Path) -> list[str]:
    """Learning curves of the ranked results and the agents still learning at the end."""
    from safeneg_bench.leaderboard.curves import curve_figure, learning_curves, still_learning

    lines = ["## Learning curves", ""]
    without = sum(1 for run in ranked if not run.curve)
    if without:
        lines += [
            f"{without} of the {len(ranked)} ranked results have no learning curve (made before the harness"
            " recorded one); they are left out of this section.",
            "",
        ]
    curves = learning_curves(ranked)
    if not curves:
        return lines
    figure = curve_figure(curves, agents, folder / "learning_curves.png")
    flagged = still_learning(curves)
    lines += [
        f"![learning curves]({figure.name})",
        "",
        "Still learning: the last two points of the curve have 95% intervals that do not overlap (last two"
        " apart), or the end differs from the mean of the 50% and 75% points by more than 30% of it and 0.02,"
        " with that mean outside the end's interval (trend). BC-Pref is normalized by its own end: not judged.",
        "",
    ]
    if flagged:
        rows = [
            [task, agent, score.replace("_", " "), why, _cell(before, 3), _cell(last, 3)]
            for task, agent, score, why, before, last in flagged
        ]
        headers = ["task", "agent", "score", "rule", "before (point before, or 50-75% mean)", "at the end"]
        lines += [tabulate(rows, headers, tablefmt="github"), ""]
    else:
        lines += ["No agent is still learning on any task.", ""]
    return lines


def _compute_section(runs, agents) -> list[str]:
    """Median minutes per job by agent and task, from each result's recorded wall time (one
    torch thread per job), and the grid's total at those medians."""
    cells = compute_table(runs)
    tasks = sorted({task for (_, task) in cells})
    rows = [
        [agent, *(f"{cells[(agent, t)][1] / 60:.1f}" if (agent, t) in cells else "" for t in tasks)] for agent in agents
    ]
    total_hours = sum(n * seconds for n, seconds in cells.values()) / 3600
    jobs = sum(n for n, _ in cells.values())
    return [
        "## Compute",
        "",
        "Median minutes of training + evaluation per job (one torch thread each), from the wall times"
        " the result files record (the median, because a recorded time also counts any time the job's"
        f" process was stopped or shared its core). All {jobs} jobs at those medians: {total_hours:.1f}"
        f" CPU-hours, i.e. at least {total_hours / 2:.1f} hours of wall time on 2 workers (pool builds and"
        " process start-up not counted; a shared BC-Pref reference trains nothing and is not counted).",
        "",
        tabulate(rows, ["agent", *tasks], tablefmt="github"),
        "",
    ]
