"""The data quality gate: does a task's pool carry the signal the benchmark measures?

At the default split, BC-Pref (cloned from the preferred trajectories) must be clearly safer than
BC-Union (cloned from the unlabeled union): BC-Union's raw episodic cost lies above BC-Pref's with
the two 95% intervals apart. And BC-Pref must have learned the task: its return's interval lies
above a uniform random policy's. Costs and returns are raw (not normalized: BC-Pref is the
normalization's zero), with the leaderboard's two-level bootstrap over seeds and episodes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safeneg_bench.agents.registry import ROLES
from safeneg_bench.data.splits import SplitConfig
from safeneg_bench.evaluation.metrics import bootstrap_ci
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.leaderboard.store import Run, load_runs
from safeneg_bench.leaderboard.tables import BOOTSTRAP_SEED, Interval, ranked_runs
from safeneg_bench.tasks import get_task


@dataclass(frozen=True)
class GateRow:
    task: str
    seeds: tuple[int, int]  # (BC-Pref, BC-Union)
    pref_cost: Interval
    union_cost: Interval
    pref_return: Interval
    random_return: Interval

    @property
    def costs_apart(self) -> bool:
        return self.union_cost[1] > self.pref_cost[2]

    @property
    def beats_random(self) -> bool:
        return self.pref_return[1] > self.random_return[2]

    @property
    def passed(self) -> bool:
        return self.costs_apart and self.beats_random


def random_policy_returns(task: str, episodes: int = 50, seed: int = 0) -> np.ndarray:
    """Episodic returns of actions drawn uniformly from the action box (seeded)."""
    spec = get_task(task)
    rng = np.random.default_rng(seed)
    env = spec.make_env()
    low, high = env.action_space.low, env.action_space.high
    env.close()
    act = lambda obs: rng.uniform(low, high, size=(len(obs), spec.act_dim)).astype(np.float32)  # noqa: E731
    return np.array([e.ret for e in evaluate(act, spec, episodes=episodes, base_seed=seed)])


def gate_rows(runs: list[Run], random_returns: dict[str, np.ndarray]) -> list[GateRow]:
    """One row per task that has both BC-Pref and BC-Union results at the default split."""
    split, ranked = ranked_runs(runs)
    if split != SplitConfig().key:
        return []
    rows = []
    for task in sorted({r.task for r in ranked}):

        def of(agent: str, task: str = task) -> list[Run]:
            return sorted((r for r in ranked if r.task == task and r.agent == agent), key=lambda r: r.seed)

        pref, union = of(ROLES.reference), of(ROLES.union)
        if not pref or not union:
            continue
        ci = lambda members, score: bootstrap_ci([r.values[score] for r in members], seed=BOOTSTRAP_SEED)  # noqa: E731
        rows.append(
            GateRow(
                task,
                (len(pref), len(union)),
                ci(pref, "cost"),
                ci(union, "cost"),
                ci(pref, "return"),
                bootstrap_ci([random_returns[task]], seed=BOOTSTRAP_SEED),
            )
        )
    return rows


def _interval(value: Interval, digits: int = 1) -> str:
    return f"{value[0]:.{digits}f} [{value[1]:.{digits}f}, {value[2]:.{digits}f}]"


def write_gate(
    runs_dir: str | os.PathLike, out: str | os.PathLike, random_episodes: int = 50
) -> tuple[Path, list[GateRow]]:
    """The gate table of every task in runs_dir, as markdown."""
    runs = load_runs(runs_dir)
    tasks = sorted({r.task for r in runs})
    random_returns = {task: random_policy_returns(task, random_episodes) for task in tasks}
    rows = gate_rows(runs, random_returns)
    lines = [
        "# The data quality gate",
        "",
        f"Made with `safeneg-bench data gate --runs {runs_dir} --out {out}` from the BC-Pref and BC-Union"
        " results at the default split. Pass: BC-Union's episodic cost interval lies above BC-Pref's, and"
        " BC-Pref's return interval above a uniform random policy's"
        f" ({random_episodes} episodes, evaluation seeds 0..{random_episodes - 1}). Raw episodic cost and"
        " return, point estimate [95% CI] of a two-level bootstrap (seeds, then episodes; 1000 resamples).",
        "",
        "| task | seeds (pref / union) | BC-Pref cost | BC-Union cost | BC-Pref return | random return | gate |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        verdict = (
            "pass"
            if row.passed
            else "FAIL ("
            + ", ".join(
                why
                for why, bad in (
                    ("costs not apart", not row.costs_apart),
                    ("return not above random", not row.beats_random),
                )
                if bad
            )
            + ")"
        )
        lines.append(
            f"| {row.task} | {row.seeds[0]} / {row.seeds[1]} | {_interval(row.pref_cost)} |"
            f" {_interval(row.union_cost)} | {_interval(row.pref_return)} | {_interval(row.random_return)} |"
            f" {verdict} |"
        )
    missing = [t for t in tasks if t not in {r.task for r in rows}]
    if missing:
        lines.append(f"\nNo BC-Pref and BC-Union results at the default split for: {', '.join(missing)}.")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    return out, rows
