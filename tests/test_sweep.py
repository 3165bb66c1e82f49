"""Sweeps: parallel workers, kill-and-resume, Ray; all on real tiny jobs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from safeneg_bench.data import SplitConfig
from safeneg_bench.runs.ablations import ABLATIONS, ablation_splits
from safeneg_bench.runs.runner import DataConfig, Job, RunSettings
from safeneg_bench.runs.sweep import run_sweep

TINY_DATA = DataConfig("contrast", 30, 0)
TINY_SPLIT = SplitConfig(n_neg=4, n_union=8, union_neg_fraction=0.5)
TINY = ["--profile", "smoke", "--source", "contrast", "--pool-size", "30", "--n-neg", "4", "--n-union", "8"]


def _episodes(out: Path) -> dict:
    return {str(p.relative_to(out)): json.loads(p.read_text())["episodes"] for p in sorted(out.rglob("seed*.json"))}


def test_ablation_grids_vary_one_field():
    splits = ablation_splits("neg_size")
    assert [s.n_neg for s in splits] == list(ABLATIONS["neg_size"][1])
    assert {s.n_union for s in splits} == {500}
    assert [s.union_neg_fraction for s in ablation_splits("union_ratio")] == [0.2, 0.35, 0.5, 0.65, 0.8]
    with pytest.raises(ValueError, match="unknown ablation"):
        ablation_splits("neg_sizes")


@pytest.mark.slow
def test_two_workers_give_the_same_results_as_one(tmp_path):
    jobs = [Job("bc-union", "point-circle2", seed, TINY_SPLIT) for seed in (0, 1)]
    for workers in (1, 2):
        outcome = run_sweep(jobs, RunSettings(tmp_path / f"w{workers}", "smoke", data=TINY_DATA), workers=workers,
                            log=lambda line: None)
        assert len(outcome.ok) == 2 and len(outcome.references) == 2 and not outcome.failed
    assert _episodes(tmp_path / "w1") == _episodes(tmp_path / "w2")


@pytest.mark.slow
def test_sigkilled_sweep_resumes_with_every_job_done_once(tmp_path):
    out = tmp_path / "runs"
    command = [sys.executable, "-m", "safeneg_bench.cli", "run", "--agent", "bc-union", "--task", "point-circle2",
               "--seeds", "0", "1", "2", "3", *TINY, "--workers", "2", "--out", str(out)]
    sweep = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while not list(out.rglob("seed*.json")) and time.time() < deadline and sweep.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)  # let the workers be in the middle of something
    os.killpg(sweep.pid, signal.SIGKILL)
    sweep.wait()
    before = {p: p.stat().st_mtime_ns for p in out.rglob("seed*.json")}
    assert before, "the sweep was killed before it finished any job; the test needs one"

    subprocess.run(command, check=True, capture_output=True)
    results = sorted(out.rglob("seed*.json"))
    assert len(results) == 8  # 4 bc-union jobs and their 4 references, each exactly once
    assert all(json.loads(p.read_text())["status"] == "ok" for p in results)
    assert not list(out.rglob("*.tmp"))
    for path, stamp in before.items():  # what had finished was not redone
        assert path.stat().st_mtime_ns == stamp
    rerun = subprocess.run(command, check=True, capture_output=True, text=True)
    assert "0 done, 0 failed, 4 already there" in rerun.stdout


@pytest.mark.slow
def test_ray_backend_against_a_local_ray_instance(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        jobs = [Job("bc-union", "point-circle2", seed, TINY_SPLIT) for seed in (0, 1)]
        outcome = run_sweep(jobs, RunSettings(tmp_path / "ray", "smoke", data=TINY_DATA), backend="ray",
                            log=lambda line: None)
        assert len(outcome.ok) == 2 and not outcome.failed
    finally:
        ray.shutdown()
    local = run_sweep(jobs, RunSettings(tmp_path / "local", "smoke", data=TINY_DATA), workers=1,
                      log=lambda line: None)
    assert len(local.ok) == 2
    assert _episodes(tmp_path / "ray") == _episodes(tmp_path / "local")


def test_splits_with_the_same_preferred_set_share_one_bc_pref(tmp_path):
    from safeneg_bench.leaderboard.tables import load_runs

    other_neg = SplitConfig(n_neg=2, n_union=8, union_neg_fraction=0.5)  # only |D_N| differs: same D_P
    jobs = [Job("bc-union", "point-circle2", 0, split) for split in (TINY_SPLIT, other_neg)]
    outcome = run_sweep(jobs, RunSettings(tmp_path, "smoke", data=TINY_DATA), log=lambda line: None)
    assert len(outcome.ok) == 2 and len(outcome.references) == 2 and not outcome.failed
    references = sorted(tmp_path.glob("bc-pref/point-circle2/*/*/seed0.json"))
    records = [json.loads(p.read_text()) for p in references]
    assert sorted(r["split"]["n_neg"] for r in records) == [2, 4]
    (shared, shared_path), = [(r, p) for r, p in zip(records, references) if "shared_from" in r]
    (owner, owner_path), = [(r, p) for r, p in zip(records, references) if "shared_from" not in r]
    assert shared["episodes"] == owner["episodes"]
    assert shared["dataset"]["sizes"]["non_preferred"] == shared["split"]["n_neg"]
    assert len(list(tmp_path.glob("bc-pref/**/*.pt"))) == 1  # trained once
    assert (shared_path.parent / shared["checkpoint"]).resolve() == owner_path.with_suffix(".pt").resolve()
    assert len(load_runs(tmp_path)) == 4  # the leaderboard takes the shared reference like any other


def test_jobs_that_finish_before_their_reference_are_written_after_it(tmp_path, monkeypatch):
    from safeneg_bench.runs import sweep
    from safeneg_bench.runs.runner import train_job

    def references_last(jobs, settings, *backend):  # as if every job outran the reference started before it
        for job in reversed(jobs):
            yield job, train_job(job, settings)

    other_neg = SplitConfig(n_neg=2, n_union=8, union_neg_fraction=0.5)  # shares TINY_SPLIT's BC-Pref
    jobs = [Job("bc-union", "point-circle2", 0, split) for split in (TINY_SPLIT, other_neg)]
    in_order = run_sweep(jobs, RunSettings(tmp_path / "in_order", "smoke", data=TINY_DATA), log=lambda line: None)
    monkeypatch.setattr(sweep, "_train", references_last)
    lines = []
    reversed_ = run_sweep(jobs, RunSettings(tmp_path / "reversed", "smoke", data=TINY_DATA), log=lines.append)
    assert len(reversed_.ok) == len(in_order.ok) == 2 and not reversed_.failed
    assert [line.split()[1] for line in lines] == ["bc-pref", "bc-pref", "bc-union", "bc-union"]

    def results(out):
        return {str(p.relative_to(out)): {k: v for k, v in json.loads(p.read_text()).items()
                                          if k in ("episodes", "metrics", "reference", "shared_from", "status")}
                for p in sorted(out.rglob("seed*.json"))}
    assert results(tmp_path / "reversed") == results(tmp_path / "in_order")
