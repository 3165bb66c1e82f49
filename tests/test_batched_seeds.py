"""K seeds trained as one stacked model (``fit_seeds``) against K separate runs: the same training
logs and the same actions, for every built-in agent, within floating-point tolerance."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TINY_DATA, TINY_SPLIT

from helpers import toy_agent_data
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.algorithms.bc import BC, BCConfig
from safeneg_bench.algorithms.dwbc import DWBC, DWBCConfig
from safeneg_bench.algorithms.ipl import IPL, IPLConfig
from safeneg_bench.algorithms.nope import NOPE, FlowBC, FlowBCConfig, NOPEConfig, NOPEEq8, NOPEEq8Config
from safeneg_bench.algorithms.safedice import SafeDICE, SafeDICEConfig
from safeneg_bench.errors import InputError
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.runs.results import read_result
from safeneg_bench.runs.runner import Job, RunSettings, _train_and_evaluate, job_path, run_job, run_jobs
from safeneg_bench.tasks import get_task

SEEDS = [0, 1, 2]
UPDATES = 300
# Rounding differs between one seed's and a stack's matrix products, and a few hundred updates
# amplify it a little; seeds differ by orders of magnitude more than these tolerances.
LOG_TOLERANCE = dict(rtol=1e-4, atol=1e-5)
ACTION_TOLERANCE = dict(rtol=0, atol=1e-3)

NOPE_SMALL = dict(
    flow_hidden=(64, 64), q_hidden=(64, 64), flow_batch_size=16, preference_batch_size=8, warmup_fraction=0.1
)
# Small networks and batches: the equivalence does not depend on their size, the test's time does.
AGENTS = {
    "bc": (BC, BCConfig(hidden=(64, 64), batch_size=64)),
    "dwbc": (
        DWBC,
        DWBCConfig(
            actor_hidden=(64, 64),
            discriminator_branch=32,
            discriminator_hidden=64,
            batch_size=64,
            discriminator_updates=30,  # every 10th of the 300 updates
        ),
    ),
    # the authors' actor rate: at the 1e-3 a short budget gets, rounding grows past 1e-4 in 300 updates
    "safedice": (SafeDICE, SafeDICEConfig(hidden=(64, 64), batch_size=64, max_actor_lr=1e-5)),
    "ipl": (IPL, IPLConfig(hidden=(64, 64), batch_size=64, preference_batch_size=8)),
    "nope": (NOPE, NOPEConfig(**NOPE_SMALL)),
    "nope-eq8": (NOPEEq8, NOPEEq8Config(**NOPE_SMALL)),
    "flow-bc": (FlowBC, FlowBCConfig(**NOPE_SMALL)),
}


@pytest.fixture(scope="module")
def seed_data():
    """Each seed's own split, as in a sweep (a job's split is drawn with its seed)."""
    return [toy_agent_data(shift=0.5, seed=seed) for seed in SEEDS]


def assert_logs_close(stacked: list[dict], single: list[dict]) -> None:
    assert [e["update"] for e in stacked] == [e["update"] for e in single] and stacked
    for a, b in zip(stacked, single):
        assert a.keys() == b.keys()
        for key in a:  # NaN where a loss is not computed yet (equal_nan)
            np.testing.assert_allclose(a[key], b[key], **LOG_TOLERANCE, err_msg=f"{key} at update {a['update']}")


@pytest.mark.parametrize("name", list(AGENTS))
def test_stacked_seeds_train_and_act_as_separate_runs(name, seed_data, tmp_path):
    agent_class, config = AGENTS[name]
    budget = Budget("test", UPDATES, checkpoints=(UPDATES // 2,))
    obs = np.concatenate([d.union.observations[:32] for d in seed_data])
    stacked = agent_class(config)
    midway: list[list[np.ndarray]] = []  # each seed's actions at the checkpoint, as the harness reads them
    logs = stacked.fit_seeds(
        seed_data,
        budget,
        SEEDS,
        on_checkpoint=lambda update: midway.append([stacked.seed_agent(k).act(obs) for k in range(3)]),
    )
    assert len(midway) == 1 and len(logs) == len(SEEDS)

    def fit_single(data, seed):
        single, seen = agent_class(config), []
        log = single.fit(data, budget, seed, on_checkpoint=lambda update: seen.append(single.act(obs)))
        return single, log, seen

    for k, (seed, data) in enumerate(zip(SEEDS, seed_data)):
        single, log, single_midway = fit_single(data, seed)
        assert_logs_close(logs[k], log)
        np.testing.assert_allclose(midway[0][k], single_midway[0], **ACTION_TOLERANCE)
        seed_agent = stacked.seed_agent(k)
        actions = seed_agent.act(obs)
        np.testing.assert_allclose(actions, single.act(obs), **ACTION_TOLERANCE)
        seed_agent.save(tmp_path / f"seed{k}.pt")  # loadable by a plain single-seed agent, acting alike
        loaded = agent_class()
        loaded.load(tmp_path / f"seed{k}.pt")
        np.testing.assert_array_equal(loaded.act(obs), actions)
    assert not np.allclose(stacked.seed_agent(0).act(obs), stacked.seed_agent(1).act(obs))  # seeds differ


@pytest.mark.slow
def test_a_sweep_trains_the_seeds_of_a_job_together_and_files_each_as_its_own(tmp_path, tiny_sweep):
    jobs, settings, outcome = tiny_sweep(2)  # BC-Union seeds 0 and 1, two workers
    assert len(outcome.ok) == 2 and len(outcome.references) == 2 and not outcome.failed
    task = get_task("point-circle2")
    for job in jobs + [job.reference() for job in jobs]:
        result = read_result(job_path(job, settings))
        assert result.seed == job.seed and result.provenance["trained_with_seeds"] == [0, 1]
        # Seed k's checkpoint, loaded by a plain agent, plays seed k's evaluation episodes again.
        agent = BC()
        agent.load(job_path(job, settings).with_suffix(".pt"))
        replay = evaluate(agent.act, task, len(result.episodes), base_seed=10_000 * (job.seed + 1))
        assert [(e.ret, e.cost) for e in replay] == [(e.ret, e.cost) for e in result.episodes]
    # The same job alone (a stack of one) logs the same training within floating-point tolerance.
    alone = run_job(jobs[1], RunSettings(tmp_path / "alone", "smoke", data=TINY_DATA))
    assert alone.provenance["trained_with_seeds"] == [1]
    assert_logs_close(list(read_result(job_path(jobs[1], settings)).train_log), list(alone.train_log))


def test_a_failing_stack_fails_every_seed_with_the_reason(tmp_path):
    settings = RunSettings(tmp_path, "smoke", data=TINY_DATA)
    jobs = [Job("bc-union", "point-circle2", seed, TINY_SPLIT, (("learning_rate", -1.0),)) for seed in (0, 1)]
    results = run_jobs(jobs, settings)
    assert [r.status for r in results] == ["failed", "failed"]
    assert all("Invalid learning rate" in r.reason for r in results)
    assert [read_result(job_path(job, settings)).status for job in jobs] == ["failed", "failed"]
    with pytest.raises(InputError, match="differ in their seed only"):
        _train_and_evaluate([jobs[0], Job("bc-union", "point-circle2", 1)], [], settings)
