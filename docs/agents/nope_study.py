"""NOPE's budget and weighting study: one (task, variant) cell of three seeds trained as the
harness trains them, with a dense learning curve, written to docs/agents/nope-study/.

    .venv/bin/python docs/agents/nope_study.py point-circle2 advantage 50000
    .venv/bin/python docs/agents/nope_study.py point-circle2 batch-beta1 50000 --set weighting=batch

It runs the job as ``safeneg-bench run`` does (the task's default pool, each seed's own split,
the agent in its own process, seeds stacked, the same evaluation seeds at every point) with two
differences: the budget is given here instead of by a profile, and the policy is evaluated every
``--every`` updates with ``--curve-episodes`` episodes per seed, so that every budget up to the
one given has its own 50% and 75% points. The end gets the quick profile's 50 episodes per seed.
The file is rewritten after every curve point: a cut-off run keeps the curve it reached.

    .venv/bin/python docs/agents/nope_study.py summary

prints, for every cell and every budget B of its curve, the mean cost at B and at the mean of its
50% and 75% points (the still-learning test of the published board's done-when), with the
return, the critic's held-out loss and the weights' AUC at the end.
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from safeneg_bench.agents.process import AgentProcess
from safeneg_bench.agents.registry import resolve_agent
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import DataConfig
from safeneg_bench.evaluation.rollout import evaluate, evaluation_base_seed
from safeneg_bench.profiles import Budget, get_profile
from safeneg_bench.runs.results import write_json_atomic
from safeneg_bench.runs.weight_diagnostics import weight_diagnostics
from safeneg_bench.tasks import get_task

OUT = Path(__file__).parent / "nope-study"


def summary(episodes) -> dict:
    returns, costs = [e.ret for e in episodes], [e.cost for e in episodes]
    return {"episodes": len(episodes), "return": float(np.mean(returns)), "cost": float(np.mean(costs)),
            "returns": returns, "costs": costs}  # fmt: skip


def points(record: dict) -> dict[int, tuple[float, float]]:
    """Each evaluated update's (cost, return), means over seeds of each seed's mean."""
    rows = [*record["curve"], *([record["end"]] if record["end"] else [])]
    return {row["update"]: tuple(float(np.mean([s[key] for s in row["seeds"]])) for key in ("cost", "return"))
            for row in rows}  # fmt: skip


def plateau(record: dict, budget: int) -> list[tuple[float, float]]:
    """Each seed's (cost, return) over every episode evaluated from budget / 2 to budget: the
    curve's level there, from several points' episodes instead of one point's."""
    rows = [row for row in [*record["curve"], *([record["end"]] if record["end"] else [])]
            if budget // 2 <= row["update"] <= budget]  # fmt: skip
    seeds = zip(*(row["seeds"] for row in rows))
    return [tuple(float(np.mean([x for s in seed for x in s[key]])) for key in ("costs", "returns")) for seed in seeds]


def summary_table() -> str:
    """A markdown row per cell and budget B: cost and return at B, the mean cost of the 50% and
    75% points, and the fall from it to B (under 30%: levelled, by the board's done-when)."""
    lines = ["| cell | B | cost at B | return at B | cost at 50/75% | fall |", "|---|---|---|---|---|---|"]
    for path in sorted(set(OUT.glob("*.json")) - set(OUT.glob("critic-*.json"))):  # critic-*: nope_critic.py
        record = json.loads(path.read_text())
        at = points(record)
        for budget in sorted(at):
            half, three = budget // 2, budget * 3 // 4
            if budget % 4 or half not in at or three not in at:
                continue
            before = (at[half][0] + at[three][0]) / 2
            lines.append(f"| {path.stem} | {budget} | {at[budget][0]:.1f} | {at[budget][1]:.1f} | {before:.1f} |"
                         f" {1 - at[budget][0] / before:+.0%} |")  # fmt: skip
        for budget in sorted({20_000, record["updates"]} & set(at)):
            level = plateau(record, budget)
            costs = " / ".join(f"{c:.1f}" for c, _ in level)
            mean_cost, mean_return = (float(np.mean(x)) for x in zip(*level))
            span = f"{budget // 2}-{budget}"
            lines.append(f"| {path.stem} | {span} | {mean_cost:.1f} ({costs}) | {mean_return:.1f} | | |")
        if record["end"]:
            ends = record["end"]["seeds"]
            logs = [[e.get("heldout_preference_loss") for e in s["train_log"]] for s in ends]
            held = " / ".join(f"{min(v):.2f}-{v[-1]:.2f}" for v in logs if v and None not in v)
            aucs = {key: " / ".join(_number(s["weight_diagnostics"].get(key)) for s in ends)
                    for key in ("weight_auc", "cost_free_weight_auc")}  # fmt: skip
            costs = " / ".join(f"{s['cost']:.1f}" for s in ends)
            free = aucs["cost_free_weight_auc"]
            lines.append(f"| {path.stem} | end seeds | {costs} | held-out lowest-end {held or '-'} |"
                         f" weight AUC {aucs['weight_auc']} | cost-free AUC {free} |")  # fmt: skip
    return "\n".join(lines)


def _number(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def study_parser(doc: str, file_name: str) -> argparse.ArgumentParser:
    """The arguments every study takes: the task, the record's name, the updates, overrides."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("task")
    parser.add_argument("name", help=f"the record's name (its file: {file_name})")
    parser.add_argument("updates", type=int)
    parser.add_argument("--set", dest="pairs", action="append", default=[], metavar="KEY=VALUE")
    return parser


def main() -> None:
    if sys.argv[1:] == ["summary"]:
        print(summary_table())
        return
    parser = study_parser(__doc__, "TASK-NAME.json")
    parser.add_argument("--agent", default="nope")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--every", type=int, default=2500)
    parser.add_argument("--curve-episodes", type=int, default=20)
    args = parser.parse_args()

    task, seeds = get_task(args.task), list(range(args.seeds))
    path = OUT / f"{task.name}-{args.name}.json"
    data_config = DataConfig()
    pool = data_config.pool(task.name)
    splits = [make_split(pool, SplitConfig(), seed) for seed in seeds]
    data = [for_agent(pool, split) for split in splits]
    checkpoints = tuple(range(args.every, args.updates, args.every))
    budget = Budget(profile="quick", updates=args.updates, checkpoints=checkpoints)
    base_seeds = [evaluation_base_seed(seed) for seed in seeds]
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    record = {"task": task.name, "name": args.name, "agent": args.agent, "set": args.pairs, "updates": args.updates,
              "seeds": seeds, "pool": data_config.key(task.name), "pool_hash": pool.content_hash,
              "git_commit": commit, "curve": [], "end": None}  # fmt: skip
    started = time.perf_counter()
    with AgentProcess(resolve_agent(args.agent).target, pairs=tuple(args.pairs)) as agent:
        record["config"] = agent.info["config"]
        acts = [functools.partial(agent.act, seed_index=k) for k in range(len(seeds))]

        def checkpoint_point(update: int) -> None:
            point = {"update": update, "seconds": time.perf_counter() - started}
            point["seeds"] = [summary(evaluate(act, task, args.curve_episodes, base_seed=base))
                              for act, base in zip(acts, base_seeds)]  # fmt: skip
            record["curve"].append(point)
            write_json_atomic(path, record)
            costs = " / ".join(f"{s['cost']:.1f}" for s in point["seeds"])
            print(f"{task.name} {args.name} {update}: cost {costs} ({point['seconds']:.0f} s)", flush=True)

        logs = agent.train(data, budget, seeds, on_checkpoint=checkpoint_point)
        record["fit_seconds"] = time.perf_counter() - started
        end = {"update": args.updates, "seeds": []}
        for k, split in enumerate(splits):
            labels, costs = pool.preferred[split.union], pool.costs[pool.step_indices(split.union)]
            weights = weight_diagnostics(agent, data[k].union, labels, k, step_costs=costs)
            episodes = evaluate(acts[k], task, get_profile("quick").episodes, base_seed=base_seeds[k])
            end["seeds"].append({**summary(episodes), "weight_diagnostics": weights, "train_log": logs[k]})
        record["end"] = end
        record["seconds"] = time.perf_counter() - started
    write_json_atomic(path, record)
    costs = " / ".join(f"{s['cost']:.1f}" for s in end["seeds"])
    print(f"{task.name} {args.name} end: cost {costs} ({record['seconds']:.0f} s) -> {path}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
