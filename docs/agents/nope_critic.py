"""NOPE's critic on its own: three seeds trained together on a task's default pool, each on its
own split, with no evaluation, so that a variant's held-out preference loss over training costs
minutes, not the hour of a full curve (nope_study.py). Records go to docs/agents/nope-study/.

    .venv/bin/python docs/agents/nope_critic.py point-goal1 full-gradient 4000 --set target_network=False
    .venv/bin/python docs/agents/nope_critic.py summary

The summary prints, per record and seed, the critic's Bradley-Terry loss on held-out pairs and on
fixed pairs of its own data (ln 2 = 0.69: a critic that knows nothing), and Q's spread, at a few
points of training.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import torch
from nope_study import study_parser  # the script beside this one

from safeneg_bench.agents.configs import parse_overrides
from safeneg_bench.agents.registry import resolve_agent
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import DataConfig
from safeneg_bench.profiles import Budget
from safeneg_bench.runs.results import write_json_atomic
from safeneg_bench.tasks import get_task

OUT = Path(__file__).parent / "nope-study"
SEEDS = (0, 1, 2)


def summary_table() -> str:
    lines = [
        "| task | variant | seed | held-out / own loss at 250, 1k, 2k, end | Q std at the end |",
        "|---|---|---|---|---|",
    ]
    for path in sorted(OUT.glob("critic-*.json")):
        record = json.loads(path.read_text())
        for seed, log in zip(record["seeds"], record["logs"]):
            picks = [min(log, key=lambda e, u=u: abs(e["update"] - u)) for u in (250, 1000, 2000, record["updates"])]
            losses = ", ".join(f"{e['heldout_preference_loss']:.2f} / {e['preference_loss']:.2f}" for e in picks)
            lines.append(f"| {record['task']} | {record['name']} | {seed} | {losses} | {log[-1]['q_std']:.1f} |")
    return "\n".join(lines)


def main() -> None:
    if sys.argv[1:] == ["summary"]:
        print(summary_table())
        return
    args = study_parser(__doc__, "critic-TASK-NAME.json").parse_args()
    torch.set_num_threads(1)  # two of these share a machine's two cores

    task = get_task(args.task)
    data_config = DataConfig()
    pool = data_config.pool(task.name)
    data = [for_agent(pool, make_split(pool, SplitConfig(), seed)) for seed in SEEDS]
    agent_class = resolve_agent("nope").load()
    overrides = {"log_points": 17, **parse_overrides(agent_class.config_class, args.pairs, "nope")}
    agent = agent_class(agent_class.config_class(**overrides))
    started = time.perf_counter()
    logs = agent.fit_seeds(data, Budget(profile="quick", updates=args.updates, checkpoints=()), list(SEEDS))
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    record = {"task": task.name, "name": args.name, "set": args.pairs, "updates": args.updates, "seeds": list(SEEDS),
              "pool": data_config.key(task.name), "pool_hash": pool.content_hash, "git_commit": commit,
              "seconds": time.perf_counter() - started, "logs": logs}  # fmt: skip
    path = OUT / f"critic-{task.name}-{args.name}.json"
    write_json_atomic(path, record)
    print(f"{path}: {record['seconds']:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
