"""What every built-in agent's training computes, to check that a change to the update code left
the arithmetic as it was: each agent trains ``UPDATES`` updates at its default (published)
sizes on a tiny real pool, as one seed and as a stack of three, on one torch thread; the trained
parameters and buffers of every module and the training logs are saved, and compared bit for bit
(``torch.equal``) with a file saved by the code before the change.

    .venv/bin/python benchmarks/training_fingerprint.py save before.pt
    # ... change the code ...
    .venv/bin/python benchmarks/training_fingerprint.py compare before.pt
"""

from __future__ import annotations

import argparse
import sys

import torch
from torch import nn

from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.registry import BUILTIN_AGENTS, REFERENCE_AGENT, resolve_agent
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ContrastSource, record_episodes
from safeneg_bench.tasks import get_task

# 50 updates cover every phase at the default fractions: NOPE's critic from update 1, DWBC's
# discriminator at every update (50 // 5,000 < 1), SafeDICE's 5 pretraining updates, then its main phase.
UPDATES = 50
STACKS = (1, 3)


def fingerprints() -> dict[str, dict]:
    """{"agent/K": {"state": {module.key: tensor}, "logs": [...]}} for every built-in agent but the reference."""
    pool = record_episodes(get_task("point-goal1"), ContrastSource(), 30, seed=0)
    split = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)
    data = [for_agent(pool, make_split(pool, split, seed)) for seed in range(max(STACKS))]
    out = {}
    for name in BUILTIN_AGENTS:
        if name == REFERENCE_AGENT:  # the class of bc-union
            continue
        for k in STACKS:
            agent = resolve_agent(name).load()()
            logs = agent.fit_seeds(data[:k], Budget("fingerprint", UPDATES), list(range(k)))
            state = {
                f"{attr}.{key}": value.clone()
                for attr, module in vars(agent).items()
                if isinstance(module, nn.Module)
                for key, value in module.state_dict().items()
            }
            out[f"{name}/{k}"] = {"state": state, "logs": logs}
            print(f"{name} K={k}: {len(state)} tensors, {sum(len(log) for log in logs)} log entries", flush=True)
    return out


def differences(before: dict, after: dict) -> list[str]:
    """What differs between two fingerprints, one line per run: tensors (bit for bit) and logs."""
    found = [f"{run}: only in one file" for run in sorted(set(before) ^ set(after))]
    for run in sorted(set(before) & set(after)):
        old, new = before[run]["state"], after[run]["state"]
        if old.keys() != new.keys():
            found.append(f"{run}: other tensors ({sorted(set(old) ^ set(new))})")
            continue
        differing = [float((old[key] - new[key]).abs().max()) for key in old if not torch.equal(old[key], new[key])]
        parts = (
            [f"{len(differing)} of {len(old)} tensors differ (max |diff| {max(differing):.3g})"] if differing else []
        )
        # repr: NaN (a loss not computed yet) equals NaN, and every float is compared exactly.
        if repr(before[run]["logs"]) != repr(after[run]["logs"]):
            parts.append("training logs differ")
        if parts:
            found.append(f"{run}: " + ", ".join(parts))
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=("save", "compare"))
    parser.add_argument("path")
    args = parser.parse_args()
    torch.set_num_threads(1)  # a sweep job's one core: the arithmetic the benchmark times
    current = fingerprints()
    if args.mode == "save":
        torch.save(current, args.path)
        return 0
    found = differences(torch.load(args.path, weights_only=True), current)
    print("\n".join(found) or "bit for bit the same")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
