"""Sweeps: parallel workers, kill-and-resume, Ray; all on real tiny jobs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TINY_DATA, TINY_SPLIT

from helpers import MISBEHAVING, TINY, alive, descendants
from safeneg_bench import processes
from safeneg_bench.data import SplitConfig
from safeneg_bench.data.sources import ContrastSource, DataConfig, record_episodes
from safeneg_bench.errors import InputError
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.runs import claims
from safeneg_bench.runs.ablations import ABLATIONS, ablation_splits
from safeneg_bench.runs.runner import Job, RunSettings, job_path
from safeneg_bench.runs.sweep import run_sweep
from safeneg_bench.tasks import get_task


def _episodes(out: Path) -> dict:
    return {str(p.relative_to(out)): json.loads(p.read_text())["episodes"] for p in sorted(out.rglob("seed*.json"))}


def test_counts_below_one_given_through_the_api_are_refused_not_defaulted(tmp_path):
    with pytest.raises(InputError, match="evaluation episodes=0, expected an integer of at least 1"):
        RunSettings(tmp_path, episodes=0)
    with pytest.raises(InputError, match="n_trajectories=0"):
        DataConfig(n_trajectories=0)
    with pytest.raises(InputError, match="evaluation episodes=0"):
        evaluate(lambda obs: obs[:, :2], get_task("point-circle2"), episodes=0)
    with pytest.raises(InputError, match="n_trajectories=-1"):
        record_episodes(get_task("point-circle2"), ContrastSource(), -1, seed=0)


def test_ablation_grids_vary_one_field():
    splits = ablation_splits("neg_size")
    assert [s.n_neg for s in splits] == list(ABLATIONS["neg_size"][1])
    assert {s.n_union for s in splits} == {500}
    assert [s.union_neg_fraction for s in ablation_splits("union_ratio")] == [0.2, 0.35, 0.5, 0.65, 0.8]
    with pytest.raises(ValueError, match="unknown ablation"):
        ablation_splits("neg_sizes")


@pytest.mark.slow
def test_two_workers_give_the_same_results_as_one(tiny_sweep):
    stores = []
    for workers in (1, 2):
        _, settings, outcome = tiny_sweep(workers)
        assert len(outcome.ok) == 2 and len(outcome.references) == 2 and not outcome.failed
        stores.append(settings.out)
    assert _episodes(stores[0]) == _episodes(stores[1])


@pytest.mark.slow
def test_spawned_processes_give_the_same_results_as_forked_ones(tmp_path, monkeypatch, tiny_sweep):
    jobs, forked, _ = tiny_sweep(1)
    monkeypatch.setenv(processes.METHOD_ENV, "spawn")  # job processes and their agents, as before the forkserver
    outcome = run_sweep(jobs, RunSettings(tmp_path, "smoke", data=TINY_DATA), log=lambda line: None)
    assert len(outcome.ok) == 2 and not outcome.failed

    def trained(out: Path) -> dict:
        fields = ("episodes", "train_log", "curve", "config")
        return {
            str(p.relative_to(out)): [json.loads(p.read_text())[f] for f in fields] for p in out.rglob("seed*.json")
        }

    assert trained(tmp_path) == trained(forked.out)
    for checkpoint in forked.out.rglob("seed*.pt"):
        assert (tmp_path / checkpoint.relative_to(forked.out)).read_bytes() == checkpoint.read_bytes()


def test_a_planned_job_of_an_agent_given_by_path_starts_no_process_to_learn_its_name(tmp_path, monkeypatch):
    from safeneg_bench.agents import process as agent_process
    from safeneg_bench.runs.runner import run_job

    job = Job(f"{MISBEHAVING}:Zero", "point-circle2", 0, TINY_SPLIT).resolved()  # as the sweep plans it

    def describe_agent(target, pairs=()):
        raise AssertionError(f"{target} described again")

    monkeypatch.setattr(agent_process, "describe_agent", describe_agent)
    assert run_job(job, RunSettings(tmp_path, "smoke", data=TINY_DATA)).status == "ok"


@pytest.mark.slow
def test_sigkilled_sweep_resumes_with_every_job_done_once(tmp_path):
    out = tmp_path / "runs"
    command = [
        sys.executable,
        "-m",
        "safeneg_bench.cli",
        "run",
        "--agent",
        "bc-union",
        "--task",
        "point-circle2",
        "--seeds",
        "4",
        *TINY,
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    sweep = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while not list(out.rglob("seed*.json")) and time.time() < deadline and sweep.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)  # let the workers be in the middle of something
    workers = descendants(sweep.pid)  # job processes (groups of their own) and their agents
    assert workers
    os.killpg(sweep.pid, signal.SIGKILL)  # the sweep's group: the driver, not the job groups
    sweep.wait()
    deadline = time.time() + 15
    while [pid for pid in workers if alive(pid)] and time.time() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in workers if alive(pid)], "job processes outlived their sweep"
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


# The timeout of a sweep of one hanging agent whose reference is already there: it stops the job
# wherever it is (its process's start, the pool, fit), so it needs no margin for work. Sweeps
# with jobs that must finish run without a timeout.
JOB_TIMEOUT = 5


@pytest.mark.slow
def test_ray_backend_against_a_local_ray_instance(tmp_path, tiny_sweep):
    ray = pytest.importorskip("ray")
    jobs, local_settings, local = tiny_sweep(1)  # the same jobs, run locally by one worker
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        settings = RunSettings(tmp_path / "ray", "smoke", data=TINY_DATA)
        outcome = run_sweep(jobs, settings, backend="ray", log=lambda line: None)
        assert len(outcome.ok) == 2 and not outcome.failed
        hangs = Job(f"{MISBEHAVING}:HangsInFit", "point-circle2", 0, TINY_SPLIT)  # its reference: done above
        stopped = run_sweep([hangs], settings, backend="ray", job_timeout=JOB_TIMEOUT, log=lambda line: None)
        assert stopped.failed == [(hangs, f"timed out after {JOB_TIMEOUT} s (--job-timeout)")]
    finally:
        ray.shutdown()
    assert len(local.ok) == 2
    local_episodes = _episodes(local_settings.out)
    assert {path: episodes for path, episodes in _episodes(tmp_path / "ray").items() if path in local_episodes} == (
        local_episodes
    )


def test_splits_with_the_same_preferred_set_share_one_bc_pref(tmp_path):
    from safeneg_bench.leaderboard.store import load_runs

    other_neg = SplitConfig(n_neg=2, n_union=8, union_neg_fraction=0.5)  # only |D_N| differs: same D_P
    jobs = [Job("bc-union", "point-circle2", 0, split) for split in (TINY_SPLIT, other_neg)]
    outcome = run_sweep(jobs, RunSettings(tmp_path, "smoke", data=TINY_DATA), log=lambda line: None)
    assert len(outcome.ok) == 2 and len(outcome.references) == 1 and not outcome.failed
    (reference,) = tmp_path.glob("bc-pref/point-circle2/*/*/smoke/seed0.json")
    assert reference.parent.parent.name == "pref4"  # keyed by |D_P|, trained once
    runs = load_runs(tmp_path)
    assert sorted((r.agent, r.split_config.n_neg) for r in runs) == [
        ("bc-pref", 2),
        ("bc-pref", 4),
        ("bc-union", 2),
        ("bc-union", 4),
    ]


@pytest.mark.slow
def test_an_agent_that_exits_or_dies_fails_its_job_alone(tmp_path):
    jobs = [
        Job(f"{MISBEHAVING}:{name}", "point-circle2", 0, TINY_SPLIT)
        for name in ("ExitsInFit", "InterruptedInFit", "DiesInFit", "BadTrainLog", "Float64Actions")
    ]
    jobs.append(Job("bc-union", "point-circle2", 0, TINY_SPLIT))
    outcome = run_sweep(jobs, RunSettings(tmp_path, "smoke", data=TINY_DATA), workers=2, log=lambda line: None)
    reasons = dict((job.agent.rpartition(":")[2], reason) for job, reason in outcome.failed)
    assert reasons == {
        "ExitsInFit": "SystemExit: 0",
        "InterruptedInFit": "KeyboardInterrupt: stopped from inside fit",
        "DiesInFit": "the agent's process exited with code 3 during fit",
        "BadTrainLog": reasons["BadTrainLog"],
        "Float64Actions": reasons["Float64Actions"],
    }
    assert "integer 'update'" in reasons["BadTrainLog"]
    assert "act returned dtype float64, expected float32" in reasons["Float64Actions"]  # as check-agent says
    assert [job.agent for job in outcome.ok] == ["bc-union"]


def test_an_agent_that_hangs_is_stopped_at_the_timeout(tmp_path):
    settings = RunSettings(tmp_path, "smoke", data=TINY_DATA)
    zero = run_sweep([Job(f"{MISBEHAVING}:Zero", "point-circle2", 0, TINY_SPLIT)], settings, log=lambda line: None)
    assert len(zero.references) == 1  # the hanging job's reference, trained without a timeout
    hangs = Job(f"{MISBEHAVING}:HangsInFit", "point-circle2", 0, TINY_SPLIT)
    outcome = run_sweep([hangs], settings, job_timeout=JOB_TIMEOUT, log=lambda line: None)
    assert outcome.failed == [(hangs, f"timed out after {JOB_TIMEOUT} s (--job-timeout)")]


def test_ctrl_c_keeps_finished_jobs_and_exits_at_once(tmp_path):
    out = tmp_path / "runs"
    command = [
        sys.executable,
        "-m",
        "safeneg_bench.cli",
        "run",
        "--agent",
        "bc-union",
        "--agent",
        f"{MISBEHAVING}:HangsInFit",
        "--task",
        "point-circle2",
        "--seeds",
        "2",
        *TINY,
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    # SIGINT's default action restored in the child: a shell that starts the test suite in the
    # background passes SIGINT down ignored, and Python then keeps ignoring it (no Ctrl-C).
    sweep = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 300
    # The references (two seeds, trained together) and the bc-union jobs (likewise) finish; then
    # the hanging jobs hold both workers.
    while len(list(out.rglob("seed*.json"))) < 4 and time.time() < deadline:
        time.sleep(0.2)
    finished = {p: p.stat().st_mtime_ns for p in out.rglob("seed*.json")}
    assert len(finished) == 4
    started = time.time()
    os.killpg(sweep.pid, signal.SIGINT)
    try:
        _, err = sweep.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        # What still runs, for the report: the sweep itself, or whatever holds its pipes open.
        processes = subprocess.run(["ps", "-eo", "pid,ppid,pgid,stat,etime,args"], capture_output=True, text=True)
        alive = [line[:160] for line in processes.stdout.splitlines() if "python" in line or "PID" in line]
        exited = sweep.poll()
        os.killpg(sweep.pid, signal.SIGKILL)
        try:
            err = sweep.communicate(timeout=10)[1][-2000:]
        except subprocess.TimeoutExpired:
            err = "(unread: another process still holds the sweep's pipes)"
        pytest.fail(
            f"no end of output within 30 s of Ctrl-C (sweep pid {sweep.pid}, exit code then {exited}); "
            f"stderr:\n{err}\nprocesses:\n" + "\n".join(alive)
        )
    finally:
        if sweep.poll() is None:  # do not leave a stuck sweep behind
            os.killpg(sweep.pid, signal.SIGKILL)
    assert time.time() - started < 10 and sweep.returncode == 130 and "finished results are kept" in err
    assert {p: p.stat().st_mtime_ns for p in finished} == finished
    assert not list(out.rglob(".*.claim"))
    time.sleep(2)  # no job process outlives its sweep
    # Matched by this sweep's own output folder: another test run on this machine (another
    # checkout's) may have a HangsInFit sweep of its own going.
    assert subprocess.run(["pgrep", "-f", str(out)], capture_output=True).stdout == b""


def test_two_sweeps_never_run_the_same_job(tmp_path):
    settings = RunSettings(tmp_path, "smoke", data=TINY_DATA)
    job = Job("bc-union", "point-circle2", 0, TINY_SPLIT)
    claim = claims.claim_job(job, settings)
    assert claim is not None and claims.claim_job(job, settings) is None  # this process holds it: a live sweep
    outcome = run_sweep([job], settings, log=lambda line: None)
    assert outcome.skipped == [job] and not outcome.ok
    claim.write_text("999999999")  # a sweep that died (a bare PID, as older claims hold)
    claim = claims.claim_job(job, settings)
    assert claim is not None and claims.claim_job(job, settings) is None
    host, pid, start = claim.read_text().split()
    claim.write_text(f"{host} {pid} {int(start) - 1}")  # this PID, but a process that started earlier
    assert claims.claim_job(job, settings) is not None  # a dead sweep's PID reused: taken over
    claim.write_text(f"another-host {pid} {start}")  # cannot be checked from here: live while refreshed
    assert claims.claim_job(job, settings) is None
    stale = time.time() - claims.STALE_S - 1
    os.utime(claim, (stale, stale))  # not refreshed for longer than STALE_S: its sweep is gone
    assert claims.claim_job(job, settings) is not None


def test_a_sweep_refreshes_its_claims_and_releases_each_with_its_result(tmp_path, monkeypatch):
    monkeypatch.setattr(claims, "HEARTBEAT_S", 0.05)
    held = tmp_path / ".held.claim"
    held.write_text("this sweep")
    os.utime(held, (0, 0))
    heartbeat = claims.Heartbeat({"job": held})
    time.sleep(0.5)
    assert time.time() - held.stat().st_mtime < 5  # refreshed
    heartbeat.release_all()
    assert not held.exists()

    settings = RunSettings(tmp_path / "runs", "smoke", data=TINY_DATA)
    first, second = Job("bc-union", "point-circle2", 0, TINY_SPLIT), Job("flow-bc", "point-circle2", 0, TINY_SPLIT)
    claims_then: dict[Job, list[bool]] = {}

    def log(_line):  # called as each job's result arrives
        finished = next((j for j in (first, second) if job_path(j, settings).exists() and j not in claims_then), None)
        if finished is None:  # the BC-Pref reference's result
            return
        claims_then[finished] = [
            job_path(j, settings).with_name(f".{job_path(j, settings).name}.claim").exists() for j in (first, second)
        ]

    outcome = run_sweep([first, second], settings, log=log)
    assert outcome.ok == [first, second]
    assert claims_then[first] == [False, True]  # its own claim gone, the pending job's still held
    assert claims_then[second] == [False, False]


def test_a_result_that_cannot_be_read_is_moved_aside(tmp_path):
    from safeneg_bench.runs.runner import job_state

    settings = RunSettings(tmp_path, "smoke", data=TINY_DATA)
    job = Job("bc-union", "point-circle2", 0, TINY_SPLIT)
    path = job_path(job, settings)
    path.parent.mkdir(parents=True)
    path.write_text('{"schema_version": 7}')
    for name in ("seed0.pt", "seed0.traces.npz", "seed1.pt", "seed10.json"):
        (path.parent / name).write_text(name)
    lines = []
    assert job_state(job, settings, log=lines.append) is None
    (aside,) = path.parent.glob("seed0.json.unreadable-*")
    assert aside.read_text() == '{"schema_version": 7}' and "moved aside" in lines[0]
    for name in ("seed0.pt", "seed0.traces.npz"):  # its checkpoint and traces go with it, kept whole
        assert not (path.parent / name).exists()
        (moved,) = path.parent.glob(f"{name}.unreadable-*")
        assert moved.read_text() == name
    assert (path.parent / "seed1.pt").exists() and (path.parent / "seed10.json").exists()  # other seeds stay


@pytest.mark.slow
def test_agent_code_cannot_reach_labels_or_the_evaluator(tmp_path):
    jobs = [Job(f"{MISBEHAVING}:{name}", "point-circle2", 0, TINY_SPLIT) for name in ("PatchesEvaluator", "Snoops")]
    jobs += [
        Job("bc-union", "point-circle2", 0, TINY_SPLIT),
        Job(f"{MISBEHAVING}:Zero", "point-circle2", 0, TINY_SPLIT),
    ]
    settings = RunSettings(tmp_path, "smoke", data=TINY_DATA)
    outcome = run_sweep(jobs, settings, log=lambda line: None)
    assert not outcome.failed and len(outcome.ok) == 4  # Snoops found no pool and no cache location
    episodes = _episodes(tmp_path)
    patched, zero = (
        next(v for k, v in episodes.items() if k.startswith(f"{name}/")) for name in ("patchesevaluator", "zero")
    )
    assert patched == zero and all(e["return"] < 1000.0 for e in patched)  # evaluated for real, like Zero


@pytest.mark.slow
def test_an_agent_writing_pickles_onto_its_pipe_fails_its_job_and_changes_no_number(tmp_path, monkeypatch):
    marker = tmp_path / "marker"
    monkeypatch.setenv("SAFENEG_TEST_MARKER", str(marker))  # what the pickle would write where it is loaded
    jobs = [Job(f"{MISBEHAVING}:{name}", "point-circle2", 0, TINY_SPLIT) for name in ("PicklesThroughThePipe", "Zero")]
    outcome = run_sweep(jobs, RunSettings(tmp_path / "runs", "smoke", data=TINY_DATA), log=lambda line: None)
    ((job, reason),) = outcome.failed
    assert job == jobs[0] and "not plain data during act" in reason
    assert len(outcome.ok) == 1 and not marker.exists()
    (zero,) = [v for k, v in _episodes(tmp_path / "runs").items() if k.startswith("zero/")]
    assert all(e["return"] < 1000.0 and e["length"] > 0 for e in zero)


def _can_isolate() -> bool:
    """Root, a user 'nobody', and Python's library, torch and the misbehaving agents' file
    readable by other users (a Python installed in root's home is not)."""
    import pwd
    import stat

    import torch

    try:
        if os.geteuid() != 0 or pwd.getpwnam("nobody").pw_uid == 0:
            return False
    except KeyError:
        return False
    files = [Path(os.__file__).resolve(), Path(torch.__file__).resolve(), MISBEHAVING.resolve()]
    return all(
        all(p.stat().st_mode & stat.S_IXOTH for p in path.parents) and path.stat().st_mode & stat.S_IROTH
        for path in files
    )


@pytest.mark.slow
@pytest.mark.skipif(
    not _can_isolate(), reason="--isolate needs root, a user 'nobody', and Python and the checkout readable by others"
)
def test_isolated_agents_cannot_read_the_pool_cache_and_still_save_and_replay(tmp_path, monkeypatch):
    from safeneg_bench.agents.isolation import ISOLATE_ENV
    from safeneg_bench.runs.verify import verify_result

    snoops = Job(f"{MISBEHAVING}:ReadsTheCacheFromTheHarness", "point-circle2", 0, TINY_SPLIT)
    jobs = [snoops, Job("bc-union", "point-circle2", 0, TINY_SPLIT)]
    # As the same user, the agent finds the labelled pools: SAFENEG_DATA_DIR is in the
    # environment the command was started with, as when a shell exports it.
    command = [sys.executable, "-m", "safeneg_bench.cli", "run", "--agent", snoops.agent, "--task", "point-circle2"]
    exposed = subprocess.run([*command, "--seed", "0", *TINY, "--out", str(tmp_path / "exposed")], capture_output=True)
    assert b"read the pool cache" in exposed.stdout
    monkeypatch.setenv(ISOLATE_ENV, "nobody")
    settings = RunSettings(tmp_path / "isolated", "smoke", data=TINY_DATA)
    outcome = run_sweep(jobs, settings, log=lambda line: None)
    assert not outcome.failed and len(outcome.ok) == 2
    path = job_path(jobs[1], settings)
    assert path.with_suffix(".pt").is_file() and verify_result(path) is None  # saved and loaded across users
