"""Writing the leaderboard: markdown tables (tabulate) and the figures next to them."""

from __future__ import annotations

import math
import os
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from tabulate import tabulate

from safeneg_bench.agents.registry import ROLES, declaration
from safeneg_bench.evaluation.metrics import COMPARABLE_RETURN_BAND, SCORES, comparable_return
from safeneg_bench.leaderboard import plots
from safeneg_bench.leaderboard.behaviour import behaviour_section
from safeneg_bench.leaderboard.store import load_store
from safeneg_bench.leaderboard.tables import (
    Headline,
    ablation_curves,
    agent_budgets,
    aggregate,
    complete_agents,
    compute_table,
    headline,
    jobs,
    keep_agents,
    probability_of_improvement,
    ranked_runs,
    score_matrices,
    select_profile,
    task_table,
)
from safeneg_bench.profiles import PROFILES, get_profile

INTRO = (
    "Every number is recomputed from the episodes in the result files. Each cell: point estimate"
    " [95% CI] from 1000 bootstrap resamples over seeds, then episodes. Normalized return: 0 = the pool's"
    " minimum episodic return, 1 = BC-Pref on the same task, split and seed. Normalized cost: 0 = BC-Pref,"
    " 1 = the maximum episodic cost (the episode length). CVaR20: mean of the worst 20% of episodes,"
    " normalized like the cost. cost/kappa: DSRL's normalized cost."
)


def _verify(runs) -> int:
    """Replay the results the board draws on (its profile and agents, every split it shows) from
    their checkpoints; refuse the board if one does not replay. Returns how many were replayed."""
    from safeneg_bench.runs.results import ResultError
    from safeneg_bench.runs.verify import verify_results

    paths = sorted({run.path for run in runs})
    for _, reason in verify_results(paths, workers=os.cpu_count() or 1):
        if reason is not None:
            raise ResultError(f"not verified: {reason}")
    return len(paths)


def _failed(failed) -> list[str]:
    """One line counting the failed results (no episodes to rank), by agent."""
    if not failed:
        return []
    agents = Counter(result.agent for result in failed)
    return [
        f"{len(failed)} failed result(s) left out, with no episodes to rank"
        f" ({', '.join(f'{a}: {n}' for a, n in sorted(agents.items()))}); each file's `reason` says why"
    ]


def _unchecked(runs) -> list[str]:
    """A line for each check the store's loading could not make here (see ``Run.unchecked``),
    counting result files."""
    lines = []
    agents = [r for r in jobs(runs) if "agent" in r.unchecked]
    if agents:
        lines.append(
            f"{len(agents)} result(s) of {', '.join(sorted({r.agent for r in agents}))}: the agent's code is not"
            " here, so the name and budget their results claim are not checked"
        )
    pools = [r for r in jobs(runs) if "pool" in r.unchecked]
    if pools:
        names = ", ".join(f"`{p}`" for p in sorted({r.split.split("/")[0] for r in pools}))
        lines.append(
            f"{len(pools)} result(s) on pool(s) not built here ({names}): their content hashes are not"
            " checked against a pool file (`safeneg-bench data build --task T` builds it)"
        )
    return lines


def _cell(value, digits: int = 2) -> str:
    point, low, high = value
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _agent_order(agents) -> list[str]:
    known = [ROLES.primary, *ROLES.baselines, ROLES.reference]
    return [a for a in known if a in agents] + sorted(a for a in agents if a not in known)


def write_leaderboard(
    runs_dir: str | os.PathLike,
    out: str | os.PathLike,
    reps: int | None = None,
    profile: str | None = None,
    verified: bool = False,
    agents: list[str] | None = None,
    complete_only: bool = False,
) -> Path:
    """Write the leaderboard (out: a folder, which gets README.md, or a .md file) with its PNG
    figures beside it; return the markdown's path. Nothing is written if any result is refused.
    ``reps``: bootstrap resamples of the cross-task intervals (rliable's, and the headline's with
    its per-task ratios; default: the ranked profile's); the per-task tables' intervals always use
    1000. ``profile``: the one profile ranked (default: the most common). ``verified``: replay the
    results the board draws on (its profile and agents) from their checkpoints first
    (:mod:`safeneg_bench.runs.verify`) and refuse the board if one does not replay; results of
    other profiles and agents are not replayed. ``agents``: rank only these. ``complete_only``:
    leave agents that lack results most agents have out of the cross-task comparisons
    (aggregates, probabilities of improvement, headline, performance profiles)."""
    loaded, failed = load_store(runs_dir)
    profile, runs, left_out = select_profile(loaded, profile)
    reps = reps or get_profile(profile).bootstrap_resamples
    runs = keep_agents(runs, agents)
    replayed = _verify(runs) if verified else 0
    out = Path(out)
    path = out if out.suffix == ".md" else out / "README.md"
    folder = path.parent
    folder.mkdir(parents=True, exist_ok=True)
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
        f"Ranked on split `{split}` ({len(jobs(ranked))} of the {len(jobs(runs))} results this board draws on under"
        f" `{runs_dir}`), each task on its pool: {pools}. Profile: `{profile}`."
        + (f" All {replayed} of those results were verified by replay from their checkpoints." if verified else ""),
        "",
    ]
    notes = _failed(failed) + left_out + incomplete + _unchecked(runs)
    lines += [f"- {line}" for line in notes] + ([""] if notes else [])

    headers = ["agent", "seeds", *(score.label for score in SCORES.values())]
    for task in sorted({t for (t, _) in table}):
        rows = [
            [agent, v["seeds"], *(_cell(v[name], score.digits) for name, score in SCORES.items())]
            for agent in agents
            if (v := table.get((task, agent)))
        ]
        lines += [f"## {task}", "", tabulate(rows, headers, tablefmt="github"), ""]

    matched = _headlines(compared, reps, COMPARABLE_RETURN_BAND)
    lines += _headline_section(matched, _headlines(compared, reps, None), table, agents, folder)
    lines += _goal_section(table, matched)

    aggregates = {
        m: aggregate(compared, m, reps) for m in ("normalized_return", "normalized_cost", "normalized_cvar20_cost")
    }
    tasks, return_scores = score_matrices(compared, "normalized_return")
    if aggregates["normalized_return"]:
        rows = [
            [agent, *(_cell(aggregates[m][agent][k], SCORES[m].digits) for m in aggregates for k in ("mean", "iqm"))]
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

    improvement = {}
    for score in (SCORES["normalized_cost"], SCORES["normalized_return"]):
        label = f"{'lower' if score.lower_is_better else 'higher'} {score.name.replace('_', ' ')}"
        improvement[label] = probability_of_improvement(compared, score.name, score.lower_is_better, reps)
    if any(improvement.values()):
        rows = [
            [b, *(_cell(improvement[k][b]) if b in improvement[k] else "" for k in improvement)]
            for b in ROLES.baselines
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
                    [
                        panel,
                        agent,
                        value,
                        *(_cell(stats[s], SCORES[s].digits) for s in ("normalized_return", "normalized_cost")),
                    ]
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
    lines += _budgets_section(ranked, agents)
    lines += _compute_section(runs, agents)
    path.write_text("\n".join(lines))
    return path


# Who stands in NOPE's place in the headline: NOPE itself; BC-Pref, trained on the true D_P (the
# ceiling); BC-Union, D_U cloned with D_N unused (the floor).
SCALE = {ROLES.primary: "headline", ROLES.reference: "ceiling", ROLES.union: "floor"}


def goal_met(nope: dict, union: dict) -> bool:
    """The question of the benchmark on one task, on point estimates: NOPE's normalized cost at
    most BC-Union's (cloning D_U, D_N unused) at a comparable normalized return
    (:func:`~safeneg_bench.evaluation.metrics.comparable_return`)."""
    return bool(
        nope["normalized_cost"][0] <= union["normalized_cost"][0]
        and comparable_return(nope["normalized_return"][0], union["normalized_return"][0])
    )


def _headlines(runs, reps: int, band: float | None) -> dict[str, Headline]:
    """The headline with each agent of :data:`SCALE` in NOPE's place, on NOPE's tasks."""
    tasks = sorted({r.task for r in runs if r.agent == ROLES.primary})
    found = {agent: headline(runs, agent, band, reps, tasks) for agent in SCALE} if tasks else {}
    return {agent: h for agent, h in found.items() if h is not None}


def _ratio(found: Headline | None) -> str:
    if found is None or found.mean is None:
        return "no comparable baseline on any task"
    return f"{_cell(found.mean)} over {len(found.per_task)} of {len(found.per_task) + len(found.without)} tasks"


def _compared(found: Headline) -> str:
    """The baseline compared on each task, and the tasks without one."""
    named = ", ".join(f"{t}: {b}" for t, (b, _) in sorted(found.per_task.items()))
    none = f"none on {', '.join(found.without)}" if found.without else ""
    return "; ".join(part for part in (named, none) if part)


def _headline_section(matched: dict, lowest: dict, table: dict, agents: list[str], folder: Path) -> list[str]:
    if ROLES.primary not in matched:
        return []
    band = COMPARABLE_RETURN_BAND
    rows = [
        [f"{agent} ({role})", f"**{_ratio(matched[agent])}**" if agent == ROLES.primary else _ratio(matched[agent])]
        for agent, role in SCALE.items()
        if agent in matched
    ]
    lines = [
        "## Headline: best comparable baseline's cost / NOPE's cost",
        "",
        f"Mean over tasks of (best baseline's mean episodic cost + 1) / (NOPE's + 1), the best baseline on a task"
        f" being the lowest-cost one of {', '.join(ROLES.baselines)} at a comparable return: a mean normalized return"
        f" at least NOPE's minus {band:g} (`comparable_return`). Above 1 NOPE costs less; the paper reports 1.64."
        f" For scale, the same statistic with {ROLES.reference} (trained on the true D_P) in NOPE's place is the"
        f" ceiling, with {ROLES.union} (D_U cloned, D_N unused) the floor.",
        "",
        tabulate(rows, ["in NOPE's place", "best comparable baseline's cost / its cost"], tablefmt="github"),
        "",
        f"Best comparable baseline per task: {_compared(matched[ROLES.primary])} (each task's ratio, with the"
        " ceiling's and the floor's, in the goal table below).",
        "",
    ]
    if ROLES.primary in lowest:
        lines += [
            "Secondary, the lowest-cost baseline whatever its return (which can be safe by doing less): "
            + "; ".join(
                f"{agent if agent == ROLES.primary else f'{SCALE[agent]} ({agent})'} {_ratio(h)}"
                for agent, h in lowest.items()
            )
            + f". Lowest-cost baseline per task: {_compared(lowest[ROLES.primary])}.",
            "",
        ]
    shaded = {
        task: cell["normalized_return"][0] - band for (task, agent), cell in table.items() if agent == ROLES.primary
    }
    figure = plots.cost_return_figure(
        table, agents, shaded, f"comparable to {ROLES.primary}'s return", {ROLES.reference: "*", ROLES.union: "s"}
    )
    path = plots.save(figure, folder / "cost_return.png")
    lines += [
        f"Cost against return on each task, the returns comparable to {ROLES.primary}'s shaded ({ROLES.reference}:"
        f" star, at (1, 0) by construction; {ROLES.union}: square):",
        "",
        f"![cost against return]({path.name})",
        "",
    ]
    return lines


def _goal_section(table: dict, matched: dict) -> list[str]:
    tasks = sorted(t for (t, a) in table if a == ROLES.primary and (t, ROLES.union) in table)
    if not tasks:
        return []
    rows, met = [], 0
    for task in tasks:
        nope, union, ablation = (
            table[(task, ROLES.primary)],
            table[(task, ROLES.union)],
            table.get((task, ROLES.flow_ablation)),
        )
        met_here = goal_met(nope, union)
        met += met_here
        ratios = []
        for agent in SCALE:
            compared = matched[agent].per_task.get(task) if agent in matched else None
            ratios.append(f"{_cell(compared[1])} ({compared[0]})" if compared else "none")
        rows.append(
            [
                task,
                *(
                    _cell(v[s], SCORES[s].digits) if v else ""
                    for s in ("normalized_cost", "normalized_return")
                    for v in (nope, union, ablation)
                ),
                f"{nope['normalized_return'][0] - union['normalized_return'][0]:+.2f}",
                "yes" if met_here else "no",
                *ratios,
            ]
        )
    band = COMPARABLE_RETURN_BAND
    return [
        f"## NOPE against {ROLES.union} and its own ablation",
        "",
        f"Does NOPE cost no more than {ROLES.union} (behaviour cloning on D_U, D_N unused) at a comparable"
        f" return, a normalized return at least {ROLES.union}'s minus {band:g}? Decided on the point estimates;"
        f" the cells give 95% CIs. {ROLES.flow_ablation} is NOPE's flow with uniform weights (no critic)."
        f" Met on **{met} of {len(tasks)}** tasks. The last three columns are the headline's ratio on each task,"
        " (best comparable baseline's cost + 1) / (the agent's + 1), with the baseline compared, for NOPE, its"
        " ceiling and its floor.",
        "",
        tabulate(
            rows,
            [
                "task",
                f"{ROLES.primary} norm. cost",
                f"{ROLES.union} norm. cost",
                f"{ROLES.flow_ablation} norm. cost",
                f"{ROLES.primary} norm. return",
                f"{ROLES.union} norm. return",
                f"{ROLES.flow_ablation} norm. return",
                f"return - {ROLES.union}'s",
                "met",
                *(f"cost ratio, {agent} ({role})" for agent, role in SCALE.items()),
            ],
            tablefmt="github",
            disable_numparse=True,
        ),
        "",
    ]


def _weights_table(ranked) -> list[str]:
    """The agents' training weights on D_U scored against the hidden labels after training
    (results' ``weight_diagnostics``, runs/weight_diagnostics.py), means over seeds per task."""
    groups = defaultdict(list)
    for run in ranked:
        if run.weight_diagnostics:
            groups[(run.task, run.agent)].append(run.weight_diagnostics)
    if not groups:
        return []

    def mean(values: list) -> str:  # None: an AUC where D_U held one label only
        values = [v for v in values if v is not None]
        return f"{np.mean(values):.2f}" if values else ""

    columns = (
        "weight_auc",
        "energy_auc",
        "preferred_weight_share",
        "preferred_sample_share",
        "cost_free_weight_auc",
        "cost_free_weight_share",
        "cost_free_sample_share",
    )
    rows = []
    for (task, agent), scores in sorted(groups.items()):
        rows.append(
            [task, agent, len(scores)]
            + [mean([s.get(key) for s in scores]) for key in columns]
            + [mean([s["effective_sample_size"] / s["samples"] for s in scores])]
        )
    header = [
        "task",
        "agent",
        "seeds",
        "weight AUC",
        "energy AUC",
        "preferred weight share",
        "preferred samples",
        "cost-free weight AUC",
        "cost-free weight share",
        "cost-free samples",
        "ESS / samples",
    ]
    return [
        "Training weights against the hidden labels, computed by the harness after training: each agent that"
        " reports its weights (NOPE's segment weights, DWBC's and SafeDICE's step weights) on every sample of"
        " its own D_U, scored by whether the sample's trajectory is preferred. AUC: the chance that a preferred"
        " sample outweighs a non-preferred one (0.5: no signal), for the weights and for the energies they"
        " come from; the preferred samples' share of the total weight beside their share of the samples (what"
        " uniform weights give); the same for whether the sample's next 10 steps are cost-free (a trajectory's"
        " label says nothing about which of its steps are safe; blank for results made before it was scored);"
        " the effective sample size of the weights over the number of samples. Means over seeds.",
        "",
        tabulate(rows, header, tablefmt="github", disable_numparse=True),
        "",
    ]


def _diagnostics_section(ranked, agents, folder: Path) -> list[str]:
    """NOPE's weights and critic over training, from the ranked results' training logs: does the
    effective sample size stay up, and has the critic's spread stopped growing?"""
    from safeneg_bench.leaderboard.curves import diagnostics_figure, training_diagnostics

    diagnostics = training_diagnostics(ranked)
    weights = _weights_table(ranked)
    if not diagnostics:
        return ["## Training diagnostics", "", *weights] if weights else []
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
        if "heldout_preference_loss" in series:
            x, values = series["heldout_preference_loss"]
            row += [f"{values.min(1).mean():.2f}", f"{values[:, -1].mean():.2f}"]
        else:
            row += ["", ""]
        rows.append(row)
    return [
        "## Training diagnostics",
        "",
        "From the training logs the results carry: `ess` is the effective sample size of NOPE's 64 segment"
        " weights (64: uniform, 1: one segment takes all), averaged over the updates since the log's previous"
        " entry; `q_std` the critic's standard deviation over a preference batch. Means over seeds at the"
        " end of training and, for `q_std`, at 75% of the budget: a ratio near 1 means the critic's spread"
        " has stopped growing; `heldout_preference_loss` the critic's Bradley-Terry loss on a fixed set of"
        " (D_U, D_N) segment pairs from trajectories it never trained on, lowest over training and at the"
        f" end: below ln 2 = {math.log(2):.2f} the critic ranks segments it has not seen.",
        "",
        tabulate(
            rows,
            [
                "task",
                "agent",
                "ess at the end (of 64)",
                "q_std at 75%",
                "q_std at the end",
                "end / 75%",
                "held-out preference loss, lowest",
                "at the end",
            ],
            tablefmt="github",
        ),
        "",
        f"![training diagnostics]({figure.name})",
        "",
        *weights,
    ]


# Agents whose median time per job is within this factor of each other train on equal compute.
EQUAL_COMPUTE_SPREAD = 1.25


def _budgets_section(ranked, agents) -> list[str]:
    """Every ranked agent's budget as its results record it (updates, batch sizes, learning
    rates, time per job), its updates per profile where its code is here to say, and what a
    built-in agent's budget-dependent schedule makes of each profile."""
    budgets = agent_budgets(ranked)
    rows = []
    for agent in (a for a in agents if a in budgets):
        budget = budgets[agent]
        declared = declaration(budget["target"], budget["overrides"])
        rows.append(
            [
                agent,
                ", ".join(f"{n:,}" for n in budget["updates"]),
                f"{budget['seconds'] / 60:.1f}",
                ", ".join(f"{p} {n:,}" for p, n in declared["updates_per_profile"].items())
                if declared
                else "(its code is not here)",
                _config_values(budget["config"], ("batch",)),
                _config_values(budget["config"], ("learning_rate", "_lr")),
                _schedule(declared),
            ]
        )
    return [
        "## Budgets",
        "",
        "Each ranked agent's gradient updates, batch sizes and learning rates as its results record them, its"
        " median minutes of training + evaluation per job (one torch thread; the Compute table has them per"
        " task), the updates its code declares for each profile, and what a budget-dependent schedule makes"
        " of each profile. " + _budget_reading(budgets),
        "",
        tabulate(
            rows,
            ["agent", "updates", "minutes per job", "updates per profile", "batch", "learning rates", "schedule"],
            tablefmt="github",
            disable_numparse=True,
        ),
        "",
    ]


def _config_values(config: dict, words) -> str:
    return ", ".join(
        f"{k} {v:g}"
        for k, v in sorted(config.items())
        if any(w in k for w in words) and isinstance(v, (int, float)) and not isinstance(v, bool)
    )


def _schedule(declared: dict | None) -> str:
    """What an agent's ``schedule`` makes of each profile's budget under its config, as its own
    process says ("" for an agent without one, or whose code is not here)."""
    schedules = (declared or {}).get("schedules", {})
    return "; ".join(
        f"{p}: " + ", ".join(f"{k} {v:g}" for k, v in schedules[p].items()) for p in schedules if p in PROFILES
    )


def _budget_reading(budgets: dict) -> str:
    """Whether the agents compared (BC-Pref, the reference, aside) had equal updates, equal
    compute (median minutes per job within :data:`EQUAL_COMPUTE_SPREAD` of each other), both or
    neither."""
    compared = {a: b for a, b in budgets.items() if a != ROLES.reference}
    if len(compared) < 2:
        return ""
    updates = sorted({n for b in compared.values() for n in b["updates"]})
    minutes = [b["seconds"] / 60 for b in compared.values()]
    equal_updates, equal_compute = len(updates) == 1, max(minutes) <= EQUAL_COMPUTE_SPREAD * min(minutes)
    spread = f"{updates[0]:,} to {updates[-1]:,} updates and {min(minutes):.1f} to {max(minutes):.1f} minutes per job"
    if equal_updates and equal_compute:
        return f"The agents compared had equal updates and about equal compute ({spread})."
    if equal_updates or equal_compute:
        equal, unequal = ("updates", "compute") if equal_updates else ("compute", "updates")
        return f"The agents compared had equal {equal}, not equal {unequal} ({spread})."
    return (
        f"The agents compared had neither equal updates nor equal compute ({spread}): each trained its own"
        " budget; the columns allow either reading."
    )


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
    torch thread per job), the total the records sum to, and the total at those medians."""
    cells = compute_table(runs)
    tasks = sorted({task for (_, task) in cells})
    rows = [
        [agent, *(f"{cells[(agent, t)][1] / 60:.1f}" if (agent, t) in cells else "" for t in tasks)] for agent in agents
    ]
    board_jobs = jobs(runs)
    recorded = sum(run.seconds for run in board_jobs) / 3600
    at_medians = sum(n * seconds for n, seconds in cells.values()) / 3600
    return [
        "## Compute",
        "",
        "Median minutes of training + evaluation per job (one torch thread each), from the wall times"
        " the result files record (the median, because a recorded time also counts any time the job's"
        f" process was stopped or shared its core). The board's {len(board_jobs)} jobs record {recorded:.1f}"
        f" CPU-hours; at those medians {at_medians:.1f}, i.e. at least {at_medians / 2:.1f} hours of wall time"
        " on 2 workers (pool builds and process start-up not counted; a BC-Pref reference that normalizes"
        " several splits is one job).",
        "",
        tabulate(rows, ["agent", *tasks], tablefmt="github"),
        "",
    ]
