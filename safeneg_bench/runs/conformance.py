"""``safeneg-bench check-agent``: does an agent keep the protocol on a tiny real task?

The agent runs in a process of its own, as in a job (:mod:`safeneg_bench.agents.process`).
Checks, in order: the class attributes; ``fit`` on a small real pool (Point-Circle2, 30
trajectories of cautious and reckless scripted controllers, split 4 / 8) with the smoke budget,
and the training log it returns; ``act`` on a batch of real observations (shape, float32,
finite, inside the action bounds, the same answer twice, a batch of one); ``save`` then ``load``
in a fresh process gives the same actions; a short real rollout. Every check that can run runs;
one that needs an earlier one that failed is reported as skipped. Each line is one line.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from safeneg_bench.agents.process import AgentError, AgentProcess, static_checks
from safeneg_bench.data import SplitConfig, for_agent, make_split
from safeneg_bench.data.sources import ensure_pool
from safeneg_bench.evaluation.rollout import ActionError, check_actions, evaluate
from safeneg_bench.profiles import budget_from
from safeneg_bench.tasks import get_task

CHECK_TASK = "point-circle2"
CHECK_POOL = ("contrast", 30, 0)
CHECK_SPLIT = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)


def check_agent(target: str, seed: int = 0, log=print) -> tuple[list[str], list[str]]:
    """Run every check on the agent ``target`` names (``module:Class`` or ``file.py:Class``);
    return (failures, skipped), each a list of one-line descriptions."""
    failures: list[str] = []
    skipped: list[str] = []

    def check(name: str, ok: bool, why: str = "") -> bool:
        log(f"  {'ok  ' if ok else 'FAIL'} {name}{'' if ok else ': ' + why}")
        if not ok:
            failures.append(f"{name}: {why}")
        return ok

    def skip(*names: str) -> None:
        for name in names:
            log(f"  skip {name} (needs the checks above)")
            skipped.append(name)

    acting = (
        "act: shape, float32, finite, inside bounds",
        "act is deterministic",
        "act takes a batch of one",
        "save/load round trip gives the same actions",
        "real rollout of 2 episodes",
    )
    try:
        agent = AgentProcess(target)
    except AgentError as err:
        check("the class loads and constructs", False, str(err))
        skip("fit on a tiny real task", *acting)
        return failures, skipped
    with agent:
        info = agent.info
        check("the class loads and constructs", True)
        for name, passed, why in static_checks(info):
            check(name, passed, why)
        table = info["updates_per_profile"]
        task = get_task(CHECK_TASK)
        pool = ensure_pool(task.name, *CHECK_POOL)
        data = for_agent(pool, make_split(pool, CHECK_SPLIT, seed))
        try:
            agent.fit(data, budget_from(table, "smoke", target), seed)
            check("fit on a tiny real task (and its training log)", True)
        except (AgentError, ValueError) as err:
            check("fit on a tiny real task (and its training log)", False, str(err))
            skip(*acting)
            return failures, skipped
        obs = data.union.observations[:16]
        try:
            first = check_actions(agent.act(obs), len(obs), task.act_dim, data.action_space.low, data.action_space.high)
            check(acting[0], np.asarray(agent.act(obs)).dtype == np.float32, "act returned another float dtype")
            check(acting[1], np.array_equal(first, agent.act(obs)), "two calls on the same input differ")
            one = np.asarray(agent.act(obs[:1]))
            check(acting[2], one.shape == (1, task.act_dim), f"got shape {one.shape}")
        except (AgentError, ActionError) as err:
            check(acting[0], False, str(err))
            skip(*acting[1:])
            return failures, skipped
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "agent.ckpt"
            try:
                agent.save(path)
                with AgentProcess(target) as loaded:
                    loaded.load(path)
                    check(
                        acting[3], np.allclose(loaded.act(obs), first, atol=1e-6), "the loaded agent acts differently"
                    )
            except AgentError as err:
                check(acting[3], False, str(err))
        try:
            episodes = evaluate(agent.act, task, episodes=2, num_envs=2, base_seed=seed)
            check(acting[4], len(episodes) == 2, f"got {len(episodes)} episodes")
        except (AgentError, ActionError) as err:
            check(acting[4], False, str(err))
    return failures, skipped
