"""Plans: a sweep's request resolved once into its jobs; the run command's arguments; --dry-run."""

import pytest
from conftest import TINY_DATA, TINY_SPLIT

from helpers import cli
from safeneg_bench.agents import registry
from safeneg_bench.runs.plan import SweepSpec, describe_plan, plan_jobs
from safeneg_bench.runs.runner import Job, job_path
from safeneg_bench.runs.sweep import failed_jobs, run_plan

# The tiny real run of the end-to-end tests (conftest's TINY_DATA and TINY_SPLIT), as a request.
TINY_SPEC = dict(tasks=("point-circle2",), profile="smoke", device="cpu", data=TINY_DATA, n_neg=4, n_union=8)


@pytest.fixture
def resolved_names(monkeypatch):
    """The agent names resolved in this process from now on, in order."""
    names = []
    resolve = registry.resolve_agent
    monkeypatch.setattr(registry, "resolve_agent", lambda name: names.append(name) or resolve(name))
    return names


@pytest.mark.slow
def test_a_sweep_resolves_each_agent_name_once(tmp_path, resolved_names):
    seeds = 3  # N = 3 jobs and their 3 references
    plan = SweepSpec(agents=("bc-union",), seeds=seeds, out=str(tmp_path), **TINY_SPEC).plan()
    outcome = run_plan(plan, log=lambda line: None)
    assert len(outcome.ok) == seeds and len(outcome.references) == seeds and not failed_jobs(plan)
    # at most N plus a constant: in fact once per name, whatever N
    assert len(resolved_names) <= seeds + 2 and sorted(resolved_names) == ["bc-pref", "bc-union"]


def test_jobs_given_one_by_one_are_resolved_once_per_name_and_planned_as_the_request(tmp_path, resolved_names):
    spec = SweepSpec(agents=("bc-union", "flow-bc"), seeds=4, out=str(tmp_path), **TINY_SPEC)
    planned = spec.plan()
    assert sorted(resolved_names) == ["bc-pref", "bc-union", "flow-bc"]
    resolved_names.clear()
    jobs = [Job(a, "point-circle2", seed, TINY_SPLIT) for seed in range(4) for a in ("bc-union", "flow-bc")]
    by_hand = plan_jobs(jobs, planned.settings)
    assert sorted(resolved_names) == ["bc-pref", "bc-union", "flow-bc"]
    assert planned.settings.data == TINY_DATA
    assert [p.path for p in by_hand.jobs] == [p.path for p in planned.jobs]
    assert all(p.path == job_path(p.job, planned.settings) for p in planned.jobs)
    assert [p.job.agent for p in planned.jobs[:4]] == ["bc-pref"] * 4  # references first
    first = planned.jobs[4]
    assert first.requested and first.reference == planned.jobs[0].job and first.updates == 200
    assert first.pool == TINY_DATA.key("point-circle2") and first.job.entry.name == "bc-union"


def test_dry_run_lists_the_jobs_and_estimates_from_the_store(tiny_sweep):
    _, settings, _ = tiny_sweep(1)  # seeds 0 and 1 of bc-union, and their references, are there
    spec = SweepSpec(agents=("bc-union",), seeds=3, out=str(settings.out), **TINY_SPEC)
    lines = describe_plan(spec.plan(), workers=2)
    assert sum(line.lstrip().startswith("done") for line in lines) == 4
    assert sum(line.lstrip().startswith("to run") for line in lines) == 2
    assert lines[-1].startswith("6 planned job(s), 2 to run: estimated compute")
    fresh = cli("run", "--agent", "bc-union", "--dry-run", "--out", settings.out / "none", *_tiny_flags())
    assert "estimated time unknown" in fresh.stdout and not (settings.out / "none").exists()


def test_run_help_shows_the_request_fields_defaults():
    text = " ".join(cli("run", "--help").stdout.split())
    assert "(default quick)" in text and "(default 50)" in text and "--dry-run" in text


def _tiny_flags() -> list[str]:
    return ["--task", "point-circle2", "--profile", "smoke", "--source", "contrast", "--pool-size", "30"]
