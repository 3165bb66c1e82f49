"""K seeds trained as one stacked model (``fit_seeds``) against K separate runs: the same training
logs and the same actions, bit for bit, for every built-in agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_DATA, TINY_SPLIT

from helpers import toy_agent_data
from safeneg_bench.agents.nn import mlp, only_seed, per_seed, seed_generators
from safeneg_bench.agents.preference import SegmentBatch
from safeneg_bench.agents.protocol import Budget
from safeneg_bench.agents.registry import BUILTIN_AGENTS, REFERENCE_AGENT, resolve_agent
from safeneg_bench.algorithms.bc import BC, BCConfig
from safeneg_bench.algorithms.dwbc import DWBC, DWBCConfig
from safeneg_bench.algorithms.ipl import IPL, IPLConfig
from safeneg_bench.algorithms.nope import NOPE, FlowBC, FlowBCConfig, NOPEConfig, NOPEEq8, NOPEEq8Config
from safeneg_bench.algorithms.safedice import SafeDICE, SafeDICEConfig
from safeneg_bench.data import for_agent, make_split
from safeneg_bench.data.views import for_reference
from safeneg_bench.errors import InputError
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.runs.results import read_result
from safeneg_bench.runs.runner import Job, RunSettings, _train_and_evaluate, job_path, run_job, run_jobs
from safeneg_bench.tasks import get_task

SEEDS = [0, 1, 2]
UPDATES = 300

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
    "safedice": (SafeDICE, SafeDICEConfig(hidden=(64, 64), batch_size=64)),
    "ipl": (IPL, IPLConfig(hidden=(64, 64), batch_size=64, preference_batch_size=8)),
    "nope": (NOPE, NOPEConfig(**NOPE_SMALL)),
    "nope-eq8": (NOPEEq8, NOPEEq8Config(**NOPE_SMALL)),
    "flow-bc": (FlowBC, FlowBCConfig(**NOPE_SMALL)),
}


@pytest.fixture(scope="module")
def seed_data():
    """Each seed's own split, as in a sweep (a job's split is drawn with its seed)."""
    return [toy_agent_data(shift=0.5, seed=seed) for seed in SEEDS]


def assert_logs_equal(stacked: list[dict], single: list[dict]) -> None:
    assert stacked
    np.testing.assert_equal(stacked, single)  # bit for bit; NaN where a loss is not computed yet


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
        assert_logs_equal(logs[k], log)
        np.testing.assert_array_equal(midway[0][k], single_midway[0])
        seed_agent = stacked.seed_agent(k)
        actions = seed_agent.act(obs)
        np.testing.assert_array_equal(actions, single.act(obs))
        seed_agent.save(tmp_path / f"seed{k}.pt")  # loadable by a plain single-seed agent, acting alike
        loaded = agent_class()
        loaded.load(tmp_path / f"seed{k}.pt")
        np.testing.assert_array_equal(loaded.act(obs), actions)
    assert not np.allclose(stacked.seed_agent(0).act(obs), stacked.seed_agent(1).act(obs))  # seeds differ


# Odd sizes: a seed's rows then fill neither whole vector registers nor whole blocks of a matrix
# kernel, and the parts of seeds 1 and 2 start off the allocator's alignment inside a stack: where
# a stack's arithmetic, computed over all its seeds at once, would differ from one seed's.
# NOPE's critics are scored at every update on a third of the data and stop after 3 scorings
# without a new best, so that the seeds of a stack stop at different updates.
NOPE_ODD = dict(
    flow_hidden=(24, 20),
    q_hidden=(24, 20),
    flow_batch_size=7,
    preference_batch_size=5,
    horizon=7,
    warmup_fraction=0.1,
    heldout_fraction=0.3,
    heldout_every=1,
    critic_patience=3,
)
ODD = {
    "bc-union": BCConfig(hidden=(24, 20), batch_size=13),
    "bc-pref": BCConfig(hidden=(24, 20), batch_size=13),
    "dwbc": DWBCConfig(
        actor_hidden=(24, 20), discriminator_branch=12, discriminator_hidden=20, batch_size=13, discriminator_updates=20
    ),
    "safedice": SafeDICEConfig(hidden=(24, 20), batch_size=13),  # 4 pretraining updates of 44
    "ipl": IPLConfig(hidden=(24, 20), batch_size=13, preference_batch_size=5, horizon=7),
    "nope": NOPEConfig(**NOPE_ODD),
    "nope-eq8": NOPEEq8Config(**NOPE_ODD),
    "flow-bc": FlowBCConfig(**NOPE_ODD),
}
ODD_UPDATES = 44


@pytest.fixture(scope="module")
def pool_seed_data(tiny_pool):
    """Each seed's own split of the tiny real pool, as an agent and as the BC-Pref reference see it."""
    splits = [make_split(tiny_pool, TINY_SPLIT, seed) for seed in SEEDS]
    return {
        "agent": [for_agent(tiny_pool, split) for split in splits],
        "reference": [for_reference(tiny_pool, split) for split in splits],
    }


def test_every_built_in_agent_has_an_odd_sized_config():
    assert set(ODD) == set(BUILTIN_AGENTS)


@pytest.mark.parametrize("name", list(ODD))
def test_a_seed_trains_bit_for_bit_alike_alone_and_in_a_stack(name, pool_seed_data):
    agent_class = resolve_agent(name).load()
    data = pool_seed_data["reference" if name == REFERENCE_AGENT else "agent"]
    budget = Budget("test", ODD_UPDATES)
    obs = np.concatenate([d.union.observations[:20] for d in data])
    stacked = agent_class(ODD[name])
    logs = stacked.fit_seeds(data, budget, SEEDS)
    if name in ("nope", "nope-eq8"):  # critics stopped, not all at once
        stopped = [next((e["update"] for e in log if not e["critic_training"]), None) for log in logs]
        assert any(stopped) and len(set(stopped)) > 1, stopped
    for k, seed in enumerate(SEEDS):  # seed 0 first in the stack, the others at an offset in it
        single = agent_class(ODD[name])
        assert_logs_equal(logs[k], single.fit(data[k], budget, seed))
        np.testing.assert_array_equal(stacked.seed_agent(k).act(obs), single.act(obs))


def test_per_seed_computes_each_seed_as_a_stack_of_one_and_stacks_the_results():
    net = mlp(5, 1, (7,), generators=seed_generators(SEEDS))
    x = torch.randn(3, 11, 5)
    batch = SegmentBatch(*(torch.randn(3, 4, 2) for _ in range(5)))

    def one_seed(x, batch, generators, scale):
        assert x.shape == (1, 11, 5) and batch.mask.shape == (1, 4, 2) and len(generators) == 1
        return {"y": net(x) * scale, "noise": torch.randn(1, 2, generator=generators[0])}, batch.mask.sum((1, 2))

    out, sums = per_seed(one_seed, x, batch, seed_generators(SEEDS), 2.0)
    assert torch.equal(sums, batch.mask.sum((1, 2)))
    for k, generator in enumerate(seed_generators(SEEDS)):
        alone = mlp(5, 1, (7,), generators=seed_generators([SEEDS[k]]))  # initialised as seed k's slice
        assert torch.equal(out["y"][k : k + 1], alone(x[k : k + 1].clone()) * 2.0)
        assert torch.equal(out["noise"][k], torch.randn(2, generator=generator))
    with only_seed(0), pytest.raises(RuntimeError, match="inside only_seed"):
        per_seed(one_seed, x, batch, seed_generators(SEEDS), 2.0)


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
    # The same job alone (a stack of one) logs the same training, bit for bit.
    alone = run_job(jobs[1], RunSettings(tmp_path / "alone", "smoke", data=TINY_DATA))
    assert alone.provenance["trained_with_seeds"] == [1]
    assert_logs_equal(list(read_result(job_path(jobs[1], settings)).train_log), list(alone.train_log))


def test_a_failing_stack_fails_every_seed_with_the_reason(tmp_path):
    settings = RunSettings(tmp_path, "smoke", data=TINY_DATA)
    jobs = [Job("bc-union", "point-circle2", seed, TINY_SPLIT, (("learning_rate", -1.0),)) for seed in (0, 1)]
    results = run_jobs(jobs, settings)
    assert [r.status for r in results] == ["failed", "failed"]
    assert all("Invalid learning rate" in r.reason for r in results)
    assert [read_result(job_path(job, settings)).status for job in jobs] == ["failed", "failed"]
    with pytest.raises(InputError, match="differ in their seed only"):
        _train_and_evaluate([jobs[0], Job("bc-union", "point-circle2", 1)], [], settings)
