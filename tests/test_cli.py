"""End-to-end tests of the real command line on tiny budgets."""

import json
from pathlib import Path

import pytest
import torch

from helpers import TINY, cli

HERE = Path(__file__).parent
TINY = [*TINY, "--workers", "1"]


def test_help_and_lists_answer():
    assert "leaderboard" in cli("--help").stdout
    assert "ant-velocity" in cli("list", "tasks").stdout
    assert "bc-pref" in cli("list", "agents").stdout


def test_unknown_names_are_one_line_errors():
    result = cli("run", "--agent", "bc-unoin", "--task", "ant-velocity", check=False)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "did you mean bc-union" in result.stderr
    result = cli("run", "--agent", "bc-union", "--task", "antvelocity", check=False)
    assert result.returncode == 2 and "did you mean ant-velocity" in result.stderr
    result = cli("run", "--agent", f"{HERE / 'misbehaving_agents.py'}:NoLoad", "--task", "ant-velocity", check=False)
    assert result.returncode == 2 and "has the protocol methods (missing fit, act, save, load)" in result.stderr
    # run refuses, before any work, what check-agent refuses of a class's declarations
    result = cli(
        "run", "--agent", f"{HERE / 'misbehaving_agents.py'}:NoConfigClass", "--task", "ant-velocity", check=False
    )
    assert result.returncode == 2 and "config_class is a dataclass (missing, or not a dataclass)" in result.stderr
    for flag, value in (
        ("--workers", "0"),
        ("--episodes", "0"),
        ("--pool-size", "0"),
        ("--out", ""),
        ("--union-neg-fraction", "1.5"),
    ):
        result = cli("run", "--agent", "bc-union", flag, value, check=False)
        assert result.returncode == 2 and flag in result.stderr, (flag, result.stderr)
    result = cli("run", "--agent", "bc-union", "--set", "beta=1", check=False)
    assert result.returncode == 2 and "BCConfig has no field 'beta'" in result.stderr
    result = cli("run", "--agent", "bc-union", "--set", "learning_rate=fast", check=False)
    assert result.returncode == 2 and "learning_rate=fast: expected float" in result.stderr


def test_counts_below_one_and_a_missing_cuda_are_one_line_errors(tmp_path):
    for args, flag in (
        (("leaderboard", "--runs", str(tmp_path), "--bootstrap-resamples", "0"), "--bootstrap-resamples"),
        (("leaderboard", "--runs", str(tmp_path), "--bootstrap-resamples", "-1"), "--bootstrap-resamples"),
        (("data", "build", "--task", "point-circle2", "--pool-size", "-1"), "--pool-size"),
    ):
        result = cli(*args, check=False)
        assert result.returncode == 2 and flag in result.stderr and "Traceback" not in result.stderr, args
    if not torch.cuda.is_available():  # refused before any job, not job by job
        result = cli(
            "run",
            "--agent",
            "bc-union",
            "--task",
            "point-circle2",
            "--device",
            "cuda",
            "--out",
            str(tmp_path),
            check=False,
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and "no CUDA device" in result.stderr
        assert not any(tmp_path.iterdir())


def test_impossible_split_fails_before_any_training(tmp_path):
    out = tmp_path / "runs"
    result = cli(
        "run",
        "--agent",
        "bc-union",
        "--task",
        "ant-velocity",
        "--profile",
        "smoke",
        "--pool-size",
        "30",
        "--out",
        out,
        check=False,
    )
    assert result.returncode == 2 and "the ant-velocity pool has" in result.stderr
    assert not out.exists()


@pytest.mark.slow
def test_run_resume_leaderboard_end_to_end(tmp_path):
    out = tmp_path / "runs"
    first = cli("run", "--agent", "bc-union", "--task", "point-circle2", "--seeds", "2", *TINY, "--out", out)
    assert "2 done, 0 failed" in first.stdout
    results = sorted(out.rglob("seed*.json"))
    assert len(results) == 4  # two bc-union jobs and their two bc-pref references
    record = json.loads(
        next(
            (out / "bc-union/point-circle2").glob("contrast-*-n30-seed0/neg4-union8-frac0.5/smoke/seed0.json")
        ).read_text()
    )
    assert record["status"] == "ok" and len(record["episodes"]) == 4
    assert len(record["dataset"]["content_hash"]) == 64 and record["provenance"]["git_commit"]
    assert record["provenance"]["versions"]["torch"] and record["config"]["batch_size"] == 512
    assert "metrics" not in record and "reference" not in record  # raw: the leaderboard normalizes
    assert len(list(out.glob("bc-pref/point-circle2/*/pref4/smoke/seed*.json"))) == 2
    stamps = {p: p.stat().st_mtime_ns for p in results}
    again = cli("run", "--agent", "bc-union", "--task", "point-circle2", "--seeds", "2", *TINY, "--out", out)
    assert "0 done, 0 failed, 2 already there" in again.stdout
    assert stamps == {p: p.stat().st_mtime_ns for p in results}

    board = cli("leaderboard", "--runs", out, "--out", tmp_path / "board", "--verified")
    text = (tmp_path / "board" / "README.md").read_text()
    assert "leaderboard written" in board.stdout and "| bc-union" in text and "Aggregate" in text
    assert "verified by replay" in text
    assert "4 of 4 result(s) verified by replay" in cli("verify", out).stdout

    # A forged result: one episode's cost lowered, consistently everywhere it appears.
    forged = next(out.glob("bc-union/**/seed0.json"))
    record = json.loads(forged.read_text())
    record["episodes"][0]["cost"] += 1.0
    record["curve"][-1]["costs"][0] += 1.0  # the curve's last point is the result's own episodes
    forged.write_text(json.dumps(record))
    failed = cli("verify", forged, check=False)
    assert failed.returncode == 1 and "replays as" in failed.stdout and str(forged) in failed.stdout
    # Without its checkpoint a result is checked by training its job again from its file alone
    # (seed 1 alone, though it was trained in a stack with seed 0), the pool rebuilt from its recipe.
    clean = forged.with_name("seed1.json")
    clean.with_suffix(".pt").unlink()
    retrained = cli("verify", "--retrain", clean, forged, check=False)
    assert retrained.returncode == 1 and f"verified {clean}" in retrained.stdout
    assert "retrains as" in retrained.stdout and "1 of 2 result(s) verified by retrain" in retrained.stdout
    refused = cli("leaderboard", "--runs", out, "--out", tmp_path / "forged", "--verified", check=False)
    assert refused.returncode == 2 and "not verified" in refused.stderr and not (tmp_path / "forged").exists()

    (results[0]).write_text("{broken")
    broken = cli("leaderboard", "--runs", out, "--out", tmp_path / "board2", check=False)
    assert broken.returncode == 2 and str(results[0]) in broken.stderr and "not valid JSON" in broken.stderr


@pytest.mark.slow
def test_demo_runs_nope_against_bc_on_the_default_pool_and_writes_the_leaderboard(tmp_path):
    # make demo's path at the smoke budget: Point-Circle2's default pool (built here, 1200
    # episodes), NOPE, BC-Union and BC-Pref through the runner, then the leaderboard and plots
    result = cli("demo", "--profile", "smoke", "--seeds", "1", "--workers", "2", "--out", tmp_path / "demo")
    assert "2 jobs run (+1 BC-Pref references)" in result.stdout and "0 failed" in result.stdout
    assert "updates: nope 200, bc-union 200, bc-pref 200" in result.stdout  # the budgets, said on screen
    assert "nope point-circle2 seed 0: 100 of 200 updates (50%)" in result.stdout  # progress as it trains
    results = sorted((tmp_path / "demo" / "runs").rglob("seed0.json"))
    assert {path.relative_to(tmp_path / "demo" / "runs").parts[0] for path in results} == {
        "nope",
        "bc-union",
        "bc-pref",
    }
    assert all("/scripted-" in str(path) for path in results)  # the default pool, not a test pool
    board = tmp_path / "demo" / "leaderboard"
    assert "| nope" in (board / "README.md").read_text() and sorted(board.glob("*.png"))
    assert f"leaderboard: {board / 'README.md'}" in result.stdout and "learning_curves.png" in result.stdout


@pytest.mark.slow
def test_same_seed_same_numbers(tmp_path):
    for name in ("a", "b"):
        cli("run", "--agent", "bc-union", "--task", "point-circle2", *TINY, "--out", tmp_path / name)
    read = lambda n: json.loads(next((tmp_path / n / "bc-union").rglob("seed0.json")).read_text())  # noqa: E731
    assert read("a")["episodes"] == read("b")["episodes"]


@pytest.mark.slow
def test_set_overrides_a_config_field_and_files_the_result_apart(tmp_path):
    out = tmp_path / "runs"
    cli(
        "run",
        "--agent",
        "bc-union",
        "--task",
        "point-circle2",
        "--seed",
        "1",
        *TINY,
        "--set",
        "learning_rate=0.001",
        "--out",
        out,
    )
    (path,) = out.glob("bc-union@learning_rate=0.001/point-circle2/*/*/smoke/seed1.json")
    record = json.loads(path.read_text())
    assert record["config"]["learning_rate"] == 0.001 and record["overrides"] == {"learning_rate": 0.001}
    assert record["seed"] == 1 and not list(out.glob("bc-union/**/seed*.json"))


@pytest.mark.slow
def test_failing_agent_is_marked_and_others_go_on(tmp_path):
    out = tmp_path / "runs"
    bad = f"{HERE / 'misbehaving_agents.py'}:RaisesInFit"
    nan = f"{HERE / 'misbehaving_agents.py'}:NaNActions"
    result = cli(
        "run",
        "--agent",
        bad,
        "--agent",
        nan,
        "--agent",
        "bc-union",
        "--task",
        "point-circle2",
        *TINY,
        "--out",
        out,
        check=False,
    )
    assert result.returncode == 1 and "1 done, 2 failed" in result.stdout
    assert "RuntimeError: this agent cannot learn" in result.stdout and "second line" not in result.stdout
    assert "non-finite action" in result.stdout
    again = cli("run", "--agent", bad, "--task", "point-circle2", *TINY, "--out", out, check=False)
    assert "1 already there" in again.stdout and "rerun them with --retry-failed" in again.stdout
    retried = cli("run", "--agent", bad, "--task", "point-circle2", *TINY, "--out", out, "--retry-failed", check=False)
    assert "0 done, 1 failed" in retried.stdout


@pytest.mark.slow
@pytest.mark.parametrize(
    "agent,ok,message",
    [
        ("bc-union", True, "conforms"),
        (f"{HERE / 'misbehaving_agents.py'}:WrongShape", False, "expected (16, 2)"),
        (f"{HERE / 'misbehaving_agents.py'}:OutOfBounds", False, "outside the action bounds"),
        (f"{HERE / 'misbehaving_agents.py'}:RaisesInFit", False, "this agent cannot learn"),
        (f"{HERE / 'misbehaving_agents.py'}:BadTrainLog", False, "integer 'update'"),
    ],
)
def test_check_agent(agent, ok, message):
    result = cli("check-agent", agent, check=False)
    assert (result.returncode == 0) == ok and message in result.stdout, result.stdout
    assert "Traceback" not in result.stdout + result.stderr
    if agent.endswith("RaisesInFit"):
        assert "skip act is deterministic" in result.stdout and "5 skipped because of them" in result.stdout


def test_check_agent_on_a_file_that_does_not_import(tmp_path):
    broken = tmp_path / "broken.py"
    broken.write_text("class Agent(:\n")
    result = cli("check-agent", f"{broken}:Agent", check=False)
    assert result.returncode == 2 and "SyntaxError" in result.stderr and result.stderr.count("\n") == 1


@pytest.mark.slow
def test_run_on_a_dsrl_layout_file_names_its_hash(tmp_path, tiny_pool):
    from helpers import write_dsrl

    dsrl = tmp_path / "OfflinePointCircle2Gymnasium-v0.hdf5"
    write_dsrl(dsrl, tiny_pool, column_shape=True)  # only DSRL's step arrays, some as (N, 1) columns
    out = tmp_path / "runs"
    tiny = [a for a in TINY if a not in ("--source", "contrast", "--pool-size", "30")]
    cli("run", "--agent", "bc-union", "--task", "point-circle2", *tiny, "--pool", dsrl, "--out", out)
    (path,) = out.glob(f"bc-union/point-circle2/file-{tiny_pool.content_hash[:12]}-n30/*/smoke/seed0.json")
    record = json.loads(path.read_text())
    assert record["dataset"]["content_hash"] == tiny_pool.content_hash and record["dataset"]["file"] == str(dsrl)
    assert record["dataset"]["source"] == "dsrl" and record["status"] == "ok"
    wrong = cli("run", "--agent", "bc-union", "--task", "point-goal1", *tiny, "--pool", dsrl, "--out", out, check=False)
    assert wrong.returncode == 2 and str(dsrl) in wrong.stderr and wrong.stderr.count("\n") == 1
    card = cli("data", "card", "--task", "point-circle2", "--pool", dsrl, "--out", tmp_path / "card")
    text = (tmp_path / "card" / "point-circle2.md").read_text()
    assert f"filed under `file-{tiny_pool.content_hash[:12]}-n30`" in text and "data build" not in text, card.stdout
