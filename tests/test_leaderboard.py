"""The leaderboard's numbers, on result files written by hand with known episodes."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from helpers import POOL, declared_updates, write_result_file
from safeneg_bench.agents.registry import BUILTIN_AGENTS
from safeneg_bench.data import SplitConfig
from safeneg_bench.data.pool import PoolError
from safeneg_bench.leaderboard.report import write_leaderboard
from safeneg_bench.leaderboard.store import Run, load_runs
from safeneg_bench.leaderboard.tables import headline, probability_of_improvement, task_table
from safeneg_bench.runs.results import ResultError, write_json_atomic

COSTS = {"bc-pref": 10.0, "nope": 20.0, "bc-union": 200.0, "dwbc": 80.0}  # mean episodic cost per agent


def _write(out, agent, task, seed, split=SplitConfig(), cost=None, **changes):
    return write_result_file(out, agent, task, seed, split, cost=COSTS[agent] if cost is None else cost, **changes)


@pytest.fixture
def runs_dir(tmp_path):
    out = tmp_path / "runs"
    for task in ("ant-velocity", "point-goal1"):
        for seed in range(3):
            for agent in COSTS:
                _write(out, agent, task, seed)
            for n_neg in (5, 10, 25, 100):  # with the default 50: the neg_size ablation
                split = SplitConfig(n_neg=n_neg)
                for agent in ("bc-pref", "nope"):
                    _write(out, agent, task, seed, split, cost=20.0 + 100.0 / n_neg if agent == "nope" else None)
    return out


def test_task_table_normalizes_against_bc_pref(runs_dir):
    runs = [r for r in load_runs(runs_dir) if r.split.endswith(SplitConfig().key)]
    table = task_table(runs)
    key = ("ant-velocity", f"{POOL}/{SplitConfig().key}")
    pref, nope = table[(*key, "bc-pref")], table[(*key, "nope")]
    assert pref["normalized_return"][0] == pytest.approx(1.0) and pref["normalized_cost"][0] == pytest.approx(0.0)
    assert nope["normalized_cost"][0] == pytest.approx((20 - 10) / (1000 - 10), abs=2e-3)
    assert nope["seeds"] == 3 and nope["normalized_cost"][1] <= nope["normalized_cost"][0] <= nope["normalized_cost"][2]


def test_headline_and_probability_of_improvement(runs_dir):
    runs = [r for r in load_runs(runs_dir) if r.split.endswith(SplitConfig().key)]
    lowest = headline(runs, band=None, reps=200)
    assert {t: b for t, (b, _) in lowest.per_task.items()} == {"ant-velocity": "dwbc", "point-goal1": "dwbc"}
    point, low, high = lowest.mean
    assert point == pytest.approx(81 / 21, rel=0.03) and low < point < high
    assert headline(runs, reps=200).per_task == lowest.per_task  # every agent at about the same return

    def shifted(runs, agent, by, task=None):  # the agent's normalized returns moved by `by`
        return [
            Run(**{**vars(r), "values": {**r.values, "normalized_return": r.values["normalized_return"] + by}})
            if r.agent == agent and task in (None, r.task)
            else r
            for r in runs
        ]

    ahead = shifted(runs, "nope", 0.08)  # within the band: the baselines still count
    assert headline(ahead, reps=50).per_task.keys() == {"ant-velocity", "point-goal1"}
    dwbc_gives_up = shifted(runs, "dwbc", -0.5, "ant-velocity")
    matched = headline(dwbc_gives_up, reps=200)
    assert {t: b for t, (b, _) in matched.per_task.items()} == {"ant-velocity": "bc-union", "point-goal1": "dwbc"}
    assert matched.mean[0] == pytest.approx((201 / 21 + 81 / 21) / 2, rel=0.03)
    assert matched.per_task["ant-velocity"][1][0] == pytest.approx(201 / 21, rel=0.03)
    far_ahead = headline(shifted(runs, "nope", 5.0), reps=50)  # no baseline reaches NOPE's return
    assert far_ahead.mean is None and far_ahead.without == ("ant-velocity", "point-goal1")
    assert headline(runs, "ipl") is None  # no results
    improvement = probability_of_improvement(runs, "normalized_cost", lower_is_better=True, reps=50)
    assert improvement["bc-union"][0] == pytest.approx(1.0) and improvement["dwbc"][0] == pytest.approx(1.0)


def test_the_ceiling_and_the_floor_put_bc_pref_and_bc_union_in_nopes_place(runs_dir, tmp_path):
    runs = [r for r in load_runs(runs_dir) if r.split.endswith(SplitConfig().key)]
    ceiling, floor = headline(runs, "bc-pref", reps=200), headline(runs, "bc-union", reps=200)
    assert {b for b, _ in ceiling.per_task.values()} == {"dwbc"}  # the cheapest of the four at its return
    assert ceiling.mean[0] == pytest.approx(81 / 11, rel=0.03)  # dwbc's cost 80 against BC-Pref's 10
    assert {b for b, _ in floor.per_task.values()} == {"dwbc"}  # BC-Union is not its own baseline
    assert floor.mean[0] == pytest.approx(81 / 201, rel=0.03)
    text = write_leaderboard(runs_dir, tmp_path / "board", reps=50).read_text()
    section = text.split("## Headline")[1].split("\n## ")[0]
    rows = {line.split("|")[1].strip(): line for line in section.splitlines() if line.startswith("| ")}
    assert rows["nope (headline)"].count("**") == 2 and "over 2 of 2 tasks" in rows["nope (headline)"]
    assert f"| {ceiling.mean[0]:.2f} [" in rows["bc-pref (ceiling)"]
    assert f"| {floor.mean[0]:.2f} [" in rows["bc-union (floor)"]
    assert "Secondary, the lowest-cost baseline whatever its return" in section
    assert "![cost against return](cost_return.png)" in section


def test_leaderboard_markdown_and_figures(runs_dir, tmp_path):
    path = write_leaderboard(runs_dir, tmp_path / "board", reps=50)
    text = path.read_text()
    for needle in (
        "## ant-velocity",
        "## Aggregate over tasks",
        "Probability of improvement",
        "Headline",
        "## Ablation: neg_size",
        "aggregate.png",
        "tasks.png",
        "ablation_neg_size.png",
        "## Compute",
        "CPU-hours",
        "## Headline: best comparable baseline's cost / NOPE's cost",
        "cost_return.png",
    ):
        assert needle in text
    figures = ("aggregate.png", "tasks.png", "ablation_neg_size.png", "performance_profiles.png", "cost_return.png")
    for figure in figures:
        assert (tmp_path / "board" / figure).stat().st_size > 1000
    assert write_leaderboard(runs_dir, tmp_path / "again", reps=50).read_text() == text  # reproducible


def test_the_goal_table_compares_nope_with_bc_union_per_task(runs_dir, tmp_path):
    text = write_leaderboard(runs_dir, tmp_path / "board", reps=50).read_text()
    assert "## NOPE against bc-union and its own ablation" in text and "Met on **2 of 2** tasks" in text
    for seed in range(3):  # NOPE now costs more than BC-Union on Ant
        _write(runs_dir, "nope", "ant-velocity", seed, cost=300.0)
    text = write_leaderboard(runs_dir, tmp_path / "again", reps=50).read_text()
    assert "Met on **1 of 2** tasks" in text
    goal_table = text.split("## NOPE against")[1].split("\n## ")[0]
    rows = {}
    for line in goal_table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] in ("ant-velocity", "point-goal1"):
            rows[cells[0]] = cells
    assert rows["ant-velocity"][8] == "no" and rows["point-goal1"][8] == "yes"
    assert float(rows["ant-velocity"][7]) == pytest.approx(0.0, abs=0.05)  # the same returns, up to their noise
    # the headline's ratio on each task: NOPE, the ceiling (BC-Pref) and the floor (BC-Union), each against dwbc
    nope, ceiling, floor = rows["point-goal1"][9:]
    assert nope.startswith("3.8") and nope.endswith("(dwbc)")  # (80 + 1) / (20 + 1)
    assert ceiling.startswith("7.") and floor.startswith("0.40") and floor.endswith("(dwbc)")
    assert rows["ant-velocity"][9].startswith("0.2")  # NOPE now costs 300: (80 + 1) / (300 + 1)


def test_results_that_do_not_add_up_are_refused(runs_dir, tmp_path):
    path = _write(runs_dir, "dwbc", "ant-velocity", 0, content_hash="b" * 64)
    with pytest.raises(ResultError, match="content_hash differs from") as info:
        write_leaderboard(runs_dir, tmp_path / "board", reps=50)
    assert str(path) in str(info.value)
    assert not (tmp_path / "board").exists()  # nothing written
    lonely = tmp_path / "lonely"
    _write(lonely, "nope", "ant-velocity", 0)
    with pytest.raises(ResultError, match="no BC-Pref result"):
        load_runs(lonely)


@pytest.mark.parametrize(
    "forge,message",
    [
        (lambda r: {**r, "episodes": r["episodes"][:1]}, "expected the quick profile's 50 seeds"),  # cherry-picked
        (lambda r: {**r, "episodes": [{**e, "seed": e["seed"] + 7} for e in r["episodes"]]}, "episode seeds"),
        (lambda r: {**r, "episodes": [{**e, "return": "high"} for e in r["episodes"]]}, "expected a finite number"),
        (lambda r: {**r, "episodes": [{**e, "cost": -1.0} for e in r["episodes"]]}, "expected >= 0"),
        (lambda r: {**r, "dataset": {**r["dataset"], "min_episodic_return": -1e6}}, "min_episodic_return differs"),
        (lambda r: {**r, "dataset": {**r["dataset"], "max_episode_cost": 1.0}}, "max_episode_cost"),
        (lambda r: {**r, "agent": "nope"}, "ranked only at the path of its identity"),
        (lambda r: {**r, "metrics": {"mean_cost": 0.0}}, "unknown field"),
        (lambda r: {**r, "episodes": {"0": 1}}, "expected list"),
        (lambda r: {**r, "updates": 1}, "updates = 1, but dwbc trains 50000 updates at the quick profile"),
        (lambda r: {**r, "agent_target": "safeneg_bench.algorithms.bc:BC"}, "agent 'dwbc' is .*dwbc:DWBC"),
        (lambda r: {**r, "provenance": {**r["provenance"], "python": "2.7"}}, "provenance: python '2.7'"),
        (lambda r: {**r, "provenance": {**r["provenance"], "versions": {"torch": "0.0"}}}, "provenance: torch '0.0'"),
        (lambda r: {**r, "provenance": {**r["provenance"], "git_commit": "forged"}}, "provenance.git_commit"),
        (lambda r: {**r, "provenance": {}}, "provenance lacks"),
        (
            lambda r: {**r, "curve": [{"update": 50_000, "episodes": 1, "returns": [9e3], "costs": [0.0]}]},
            "the curve's last point is not the result's own episodes",
        ),
        (
            lambda r: {**r, "curve": [{"update": 7, "episodes": 1, "returns": [0.0], "costs": [0.0]}]},
            "expected increasing points ending at its 50000 updates",
        ),
    ],
)
def test_forged_or_malformed_results_are_refused_naming_the_file(runs_dir, forge, message):
    path = _write(runs_dir, "dwbc", "ant-velocity", 1)
    path.write_text(json.dumps(forge(json.loads(path.read_text()))))
    with pytest.raises(ResultError, match=message) as info:
        load_runs(runs_dir)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_relabelled_copy_of_a_registered_agents_results_is_refused(runs_dir):
    for seed in range(3):
        _write(runs_dir, "bc-union", "ant-velocity", seed)
        path = write_result_file(
            runs_dir, "mystery", "ant-velocity", seed, cost=0.0, agent_target=BUILTIN_AGENTS["bc-union"]
        )
    with pytest.raises(ResultError, match="agent 'mystery' names the target of bc-pref and bc-union") as info:
        load_runs(runs_dir)
    assert str(path.parent) in str(info.value)


def test_overrides_the_config_does_not_record_are_refused(runs_dir):
    path = _write(runs_dir, "dwbc", "ant-velocity", 0, overrides={"beta": 2.0}, config={"beta": 1.0})
    with pytest.raises(ResultError, match="override beta = 2.0, but its config records beta = 1.0") as info:
        load_runs(runs_dir)
    assert str(path) in str(info.value)


def test_the_board_says_what_it_could_not_check_here(runs_dir, tmp_path):
    for seed in range(3):  # an agent whose code is not installed here; pools not built here
        write_result_file(runs_dir, "my-agent", "ant-velocity", seed)
        write_result_file(runs_dir, "my-agent", "ant-velocity", seed, pool="other-pool", content_hash="f" * 64)
        write_result_file(runs_dir, "bc-pref", "ant-velocity", seed, pool="other-pool", content_hash="f" * 64)
    text = write_leaderboard(runs_dir, tmp_path / "board", reps=50).read_text()
    assert "- 6 result(s) of my-agent: the agent's code is not here, so the name and budget" in text
    assert "result(s) on pool(s) not built here (`gait-test-n100-seed0`, `other-pool`): their content hashes" in text


def test_non_finite_numbers_and_stray_copies_are_refused(runs_dir):
    path = _write(runs_dir, "dwbc", "ant-velocity", 1)
    record = json.loads(path.read_text())
    for value in (float("inf"), float("nan")):
        record["episodes"][3]["return"] = value
        path.write_text(json.dumps(record))  # written as Infinity / NaN, which Python's json reads back
        with pytest.raises(ResultError, match="finite number"):
            load_runs(runs_dir)
    _write(runs_dir, "dwbc", "ant-velocity", 1)
    copy = path.with_name("seed1 (copy).json")
    copy.write_text(path.read_text())
    with pytest.raises(ResultError, match="not a result path") as info:
        load_runs(runs_dir)
    assert str(copy) in str(info.value)
    copy.unlink()
    folder = runs_dir / "dwbc copy"
    (folder / path.relative_to(runs_dir / "dwbc")).parent.mkdir(parents=True)
    (folder / path.relative_to(runs_dir / "dwbc")).write_text(path.read_text())
    with pytest.raises(ResultError, match="path of its identity"):
        load_runs(runs_dir)


def test_one_profile_per_board(runs_dir, tmp_path):
    before = write_leaderboard(runs_dir, tmp_path / "before", reps=50).read_text()
    for agent in ("bc-pref", "dwbc"):  # a smoke result beside the quick ones
        _write(runs_dir, agent, "ant-velocity", 0, profile="smoke", episodes=4, cost=0.0)
    text = write_leaderboard(runs_dir, tmp_path / "after", reps=50).read_text()
    line = "- 2 result(s) of other profiles left out (smoke: 2): this board ranks the quick profile\n"
    assert line in text
    assert text.replace(line, "").replace(str(tmp_path / "after"), "") == before.replace(str(tmp_path / "before"), "")
    smoke = write_leaderboard(runs_dir, tmp_path / "smoke", reps=50, profile="smoke").read_text()
    assert "Profile: `smoke`" in smoke and "## ant-velocity" in smoke and "## point-goal1" not in smoke


def _aggregate_rows(text):
    section = text.split("## Aggregate over tasks")[1].split("##")[0]
    return {
        line.split("|")[1].strip(): line
        for line in section.splitlines()
        if line.startswith("| ") and "agent" not in line
    }


def test_an_incomplete_newcomer_shrinks_the_aggregates_unless_left_out(runs_dir, tmp_path):
    before = write_leaderboard(runs_dir, tmp_path / "before", reps=50).read_text()
    write_result_file(runs_dir, "newcomer", "ant-velocity", 0, cost=30.0)  # one task, one seed
    shrunk = write_leaderboard(runs_dir, tmp_path / "shrunk", reps=50).read_text()
    assert "over 1 task(s) (ant-velocity)" in shrunk and "newcomer" in _aggregate_rows(shrunk)
    kept = write_leaderboard(runs_dir, tmp_path / "kept", reps=50, complete_only=True).read_text()
    assert "newcomer left out of the cross-task comparisons (--complete-only): it has 1 of the 6" in kept
    assert "over 2 task(s) (ant-velocity, point-goal1)" in kept and "newcomer" not in _aggregate_rows(kept)
    assert _aggregate_rows(kept) == _aggregate_rows(before)
    assert "| newcomer " in kept.split("## ant-velocity")[1].split("##")[0]  # still in its task's table
    chosen = write_leaderboard(runs_dir, tmp_path / "chosen", reps=50, agents=["bc-pref", "nope"]).read_text()
    assert set(_aggregate_rows(chosen)) == {"bc-pref", "nope"}
    with pytest.raises(ResultError, match="--agents: no ranked results of ipl"):
        write_leaderboard(runs_dir, tmp_path / "unknown", reps=50, agents=["ipl"])


def test_a_result_whose_cached_pool_has_another_hash_is_refused(runs_dir, monkeypatch, tmp_path):
    import h5py

    pool_file = tmp_path / "pools" / "ant-velocity" / f"{POOL}.hdf5"
    pool_file.parent.mkdir(parents=True)
    with h5py.File(pool_file, "w") as f:
        f.create_group("safeneg").attrs["content_hash"] = "c" * 64
    monkeypatch.setenv("SAFENEG_DATA_DIR", str(tmp_path / "pools"))
    with pytest.raises(ResultError, match="does not match the pool it names"):
        load_runs(runs_dir)
    with h5py.File(pool_file, "a") as f:
        del f["safeneg"].attrs["content_hash"]  # a pool that can no longer vouch for its results
    with pytest.raises(PoolError, match="no readable content hash") as info:
        load_runs(runs_dir)
    assert str(pool_file) in str(info.value)


def test_ablation_curves_hold_only_ablated_agents_on_common_seeds(runs_dir):
    from safeneg_bench.leaderboard.tables import ablation_curves

    before = ablation_curves(load_runs(runs_dir))["neg_size"]
    # bc-union and dwbc ran the default split only; bc-pref is the normalizer
    assert set(before) == {("ant-velocity", "nope"), ("point-goal1", "nope"), ("aggregate", "nope")}
    costs = [stats["normalized_cost"][0] for _, stats in before[("aggregate", "nope")]]
    assert [value for value, _ in before[("aggregate", "nope")]] == [5, 10, 25, 50, 100]
    assert costs[0] > costs[1] > costs[2] > costs[4]  # nope's cost falls as |D_N| grows (20 + 100 / n_neg)
    for agent in ("bc-pref", "nope"):  # one more seed at one value only
        _write(runs_dir, agent, "ant-velocity", 7, SplitConfig(n_neg=5), cost=500.0 if agent == "nope" else None)
    assert ablation_curves(load_runs(runs_dir))["neg_size"] == before  # seed 7 is not at every value
    shutil.rmtree(runs_dir / "nope" / "point-goal1")
    assert set(ablation_curves(load_runs(runs_dir))["neg_size"]) == {("ant-velocity", "nope")}  # no 1-task aggregate


def test_a_result_labelled_under_another_return_floor_is_refused(runs_dir):
    path = _write(runs_dir, "dwbc", "point-goal1", 1)
    record = json.loads(path.read_text())
    record["dataset"]["return_floor"] += 1.0  # made before the task's floor changed
    path.write_text(json.dumps(record))
    with pytest.raises(ResultError, match="return_floor") as info:
        load_runs(runs_dir)
    assert str(path) in str(info.value)


def test_quality_gate_passes_apart_costs_and_fails_overlapping_ones(tmp_path):
    from safeneg_bench.leaderboard.gate import gate_rows

    out = tmp_path / "runs"
    for seed in range(3):
        _write(out, "bc-pref", "ant-velocity", seed, cost=10.0)
        _write(out, "bc-union", "ant-velocity", seed, cost=200.0)
        _write(out, "bc-pref", "point-goal1", seed, cost=10.0)
        _write(out, "bc-union", "point-goal1", seed, cost=10.0)  # as safe as BC-Pref
    random_returns = {"ant-velocity": np.zeros(20), "point-goal1": np.full(20, 150.0)}  # BC-Pref earns ~100
    rows = {row.task: row for row in gate_rows(load_runs(out), random_returns)}
    assert rows["ant-velocity"].passed and rows["ant-velocity"].seeds == (3, 3)
    assert not rows["point-goal1"].costs_apart and not rows["point-goal1"].beats_random


def test_quality_gate_markdown_names_each_task_and_verdict(tmp_path, monkeypatch):
    from safeneg_bench.leaderboard import gate

    out = tmp_path / "runs"
    for seed in range(3):
        _write(out, "bc-pref", "ant-velocity", seed, cost=10.0)
        _write(out, "bc-union", "ant-velocity", seed, cost=200.0)
        _write(out, "bc-pref", "point-goal1", seed, cost=10.0)  # no BC-Union here
    monkeypatch.setattr(gate, "random_policy_returns", lambda task, episodes: np.zeros(episodes))
    path, rows = gate.write_gate(out, tmp_path / "gate.md", random_episodes=10)
    text = path.read_text()
    assert [r.task for r in rows] == ["ant-velocity"]
    assert "| ant-velocity | 3 / 3 |" in text and "| pass |" in text
    assert "No BC-Pref and BC-Union results at the default split for: point-goal1." in text


def test_random_policy_returns_are_seeded():
    from safeneg_bench.leaderboard.gate import random_policy_returns

    first = random_policy_returns("point-circle2", episodes=2, seed=3)
    assert np.array_equal(first, random_policy_returns("point-circle2", episodes=2, seed=3))
    assert abs(first.mean()) < 3.0  # a random Point robot earns next to nothing


def test_compute_table_counts_jobs_and_their_recorded_seconds(runs_dir):
    from safeneg_bench.leaderboard.tables import compute_table

    cells = compute_table(load_runs(runs_dir))
    assert cells[("dwbc", "ant-velocity")] == (3, 60.0)  # 3 seeds of 60 s
    assert cells[("nope", "ant-velocity")] == (15, 60.0)  # and the 4 ablation splits
    assert cells[("bc-pref", "ant-velocity")] == (3, 60.0)  # one reference per seed serves all five splits
    path = _write(runs_dir, "dwbc", "ant-velocity", 0)
    record = json.loads(path.read_text())
    write_json_atomic(path, {**record, "wall_time_s": {"fit": 3000.0, "evaluate": 10.0}})  # stopped for an hour
    assert compute_table(load_runs(runs_dir))[("dwbc", "ant-velocity")] == (3, 60.0)


def test_each_task_is_ranked_on_its_own_most_used_pool(tmp_path):
    from safeneg_bench.leaderboard.tables import ranked_runs

    out = tmp_path / "runs"
    for seed in range(3):
        for agent in ("bc-pref", "nope"):
            _write(out, agent, "ant-velocity", seed, pool="zoo-aaa-n1500-seed0")
            _write(out, agent, "point-goal1", seed, pool="scripted-bbb-n700-seed0")
    for agent in ("bc-pref", "nope"):  # one seed on an older pool
        _write(out, agent, "point-goal1", 0, pool="scripted-old-n700-seed0")
    split, ranked = ranked_runs(load_runs(out))
    assert split == SplitConfig().key
    assert {(r.task, r.split.split("/")[0]) for r in ranked} == {
        ("ant-velocity", "zoo-aaa-n1500-seed0"),
        ("point-goal1", "scripted-bbb-n700-seed0"),
    }
    text = write_leaderboard(out, tmp_path / "board", reps=50).read_text()
    assert "## ant-velocity" in text and "## point-goal1" in text and "over 2 task(s)" in text


def test_aggregate_keeps_every_agent_on_the_seeds_they_all_have(runs_dir):
    from safeneg_bench.leaderboard.tables import score_matrices

    next((runs_dir / "nope" / "point-goal1").glob("*/neg50-*/quick/seed2.json")).unlink()  # nope lacks one job
    tasks, matrices = score_matrices(
        [r for r in load_runs(runs_dir) if r.split.endswith(SplitConfig().key)], "normalized_cost"
    )
    assert tasks == ["ant-velocity", "point-goal1"]
    assert set(matrices) == set(COSTS)  # nope is kept, on the seeds every agent has everywhere: 0 and 1
    assert all(m.shape == (2, 2) for m in matrices.values())


def _curve(costs_by_fraction, updates, episodes=10):
    return tuple(
        {
            "update": round(f * updates),
            "episodes": episodes,
            "returns": [100.0 + (i % 5) - 2 for i in range(episodes)],  # about as the final episodes scatter
            "costs": [c + (i % 3) - 1 for i in range(episodes)],
        }
        for f, c in costs_by_fraction
    )


def test_learning_curves_flag_an_agent_still_learning(tmp_path):
    from safeneg_bench.leaderboard.curves import learning_curves, still_learning

    out = tmp_path / "runs"
    for seed in range(3):
        # nope has levelled over the last half; dwbc jumps from 400 to 80 at the end
        for agent, cost_at_50, cost_at_75 in (("bc-pref", 10.0, 10.0), ("nope", 20.0, 20.0), ("dwbc", 420.0, 400.0)):
            final = COSTS[agent]
            points = [(0.1, 500.0), (0.25, 450.0), (0.5, cost_at_50), (0.75, cost_at_75)]  # the end: its own episodes
            _write(out, agent, "ant-velocity", seed, cost=final, curve=_curve(points, declared_updates(agent)))
    curves = learning_curves(load_runs(out))
    assert [f for f, _ in curves[("ant-velocity", "nope")]] == [0.1, 0.25, 0.5, 0.75, 1.0]
    assert [(task, agent, score) for task, agent, score, *_ in still_learning(curves)] == [
        ("ant-velocity", "dwbc", "normalized_cost")
    ]
    text = write_leaderboard(out, tmp_path / "board", reps=50).read_text()
    assert "![learning curves](learning_curves.png)" in text and "| ant-velocity | dwbc    | normalized cost" in text
    assert (tmp_path / "board" / "learning_curves.png").stat().st_size > 1000


def _synthetic(costs, width=0.02, agent="nope"):
    """A curve at 10/25/50/75/100% of the budget whose normalized cost takes ``costs``."""
    points = [(f, {"normalized_return": (1.0, 0.9, 1.1), "normalized_cost": (c, c - width, c + width)})
              for f, c in zip((0.1, 0.25, 0.5, 0.75, 1.0), costs)]  # fmt: skip
    return {("point-circle2", agent): points}


@pytest.mark.parametrize(
    "costs, width, agent, expected",
    [
        ((0.30, 0.30, 0.31, 0.30, 0.30), 0.02, "nope", []),  # flat
        ((0.36, 0.13, 0.11, 0.07, 0.03), 0.03, "nope", ["trend"]),  # falls at every point, neighbours overlap
        ((0.05, 0.08, 0.04, 0.07, 0.05), 0.04, "nope", []),  # noise around a level
        ((0.30, 0.30, 0.30, 0.30, 0.10), 0.02, "nope", ["last two apart"]),  # a jump at the end
        ((0.36, 0.13, 0.11, 0.07, 0.03), 0.03, "bc-pref", []),  # normalized by its own end
        ((0.30, 0.30, 0.30, 0.30, 0.10), 0.02, "bc-pref", []),  # not even a jump at the end
    ],
)
def test_the_still_learning_rule_sees_trends_not_noise(costs, width, agent, expected):
    from safeneg_bench.leaderboard.curves import still_learning

    flagged = still_learning(_synthetic(costs, width, agent))
    assert [why for _, _, score, why, _, _ in flagged if score == "normalized_cost"] == expected


@pytest.mark.slow
def test_the_published_nope_curve_on_point_circle2_is_flagged_still_learning(tmp_path):
    from safeneg_bench.leaderboard.curves import learning_curves, still_learning

    published = Path(__file__).parents[1] / "leaderboards" / "runs"
    pool = "scripted-2bd0987c31-n1200-seed0"
    for agent, split in (("nope", SplitConfig().key), ("bc-pref", "pref250")):
        folder = Path(agent) / "point-circle2" / pool / split / "quick"
        shutil.copytree(published / folder, tmp_path / "runs" / folder)
    flagged = still_learning(learning_curves(load_runs(tmp_path / "runs")))
    assert ("point-circle2", "nope", "normalized_cost", "trend") in [f[:4] for f in flagged]


def test_training_diagnostics_show_the_critic_still_growing_or_levelled(tmp_path):
    from safeneg_bench.leaderboard.curves import training_diagnostics

    out = tmp_path / "runs"
    for seed in range(2):
        for agent in COSTS:
            log, updates = (), declared_updates(agent)
            if agent in ("nope", "dwbc"):  # nope's critic levels off at 50; dwbc logs no ess / q_std
                log = tuple(
                    {
                        "update": u,
                        "ess": 24.0 + seed,
                        "q_std": min(u / updates, 0.5) * 100,
                        "heldout_preference_loss": 0.5 + u / updates,  # lowest 0.6 at the first entry
                        "loss": 1.0,
                    }
                    if agent == "nope"
                    else {"update": u, "loss": 1.0}
                    for u in range(updates // 10, updates + 1, updates // 10)
                )
            _write(out, agent, "ant-velocity", seed, train_log=log)
    diagnostics = training_diagnostics(load_runs(out))
    assert set(diagnostics) == {("ant-velocity", "nope")}
    fractions, q_std = diagnostics[("ant-velocity", "nope")]["q_std"]
    assert fractions[0] == 0.1 and fractions[-1] == 1.0 and q_std.shape == (2, 10)
    text = write_leaderboard(out, tmp_path / "board", reps=50).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| ant-velocity | nope"))
    assert [float(cell) for cell in row.strip("|").split("|")[2:]] == [24.5, 50.0, 50.0, 1.0, 0.6, 1.5]
    assert (tmp_path / "board" / "training_diagnostics.png").stat().st_size > 1000


def test_the_training_weights_scores_are_tabled_per_task_with_the_energies_beside(tmp_path):
    out = tmp_path / "runs"
    for seed in range(2):
        for agent in COSTS:
            scores = {}
            if agent in ("nope", "dwbc"):  # dwbc reports no energies here: its cell stays empty
                scores = {"samples": 1000, "preferred_sample_share": 0.5, "preferred_weight_share": 0.6 + 0.1 * seed}
                scores.update(effective_sample_size=400.0, weight_auc=0.7 + 0.1 * seed)
                if agent == "nope":  # scored against cost-free steps too; dwbc's results predate that
                    scores.update(energy_auc=0.9, cost_free_weight_auc=0.3, cost_free_sample_share=0.8)
                    scores["cost_free_weight_share"] = 0.7
            _write(out, agent, "ant-velocity", seed, weight_diagnostics=scores)
    lines = write_leaderboard(out, tmp_path / "board", reps=50).read_text().splitlines()
    header = next(i for i, line in enumerate(lines) if "weight AUC" in line)
    rows = {line.split("|")[2].strip(): line.strip("|").split("|")[2:] for line in lines[header + 2 : header + 4]}
    assert [cell.strip() for cell in rows["nope"]] == [
        "2",
        "0.75",
        "0.90",
        "0.65",
        "0.50",
        "0.30",
        "0.70",
        "0.80",
        "0.40",
    ]
    assert [cell.strip() for cell in rows["dwbc"]] == ["2", "0.75", "", "0.65", "0.50", "", "", "", "0.40"]


def _third_party_store(out):
    """Built-in agents on two tasks and my-agent, whose code is not here, on the second only;
    every result has a learning curve."""
    for seed in range(2):
        for task in ("ant-velocity", "point-goal1"):
            for agent in COSTS:
                curve = _curve([(0.5, COSTS[agent]), (0.75, COSTS[agent])], declared_updates(agent))
                _write(out, agent, task, seed, curve=curve)
        curve = _curve([(0.5, 30.0), (0.75, 30.0)], 30_000)
        write_result_file(out, "my-agent", "point-goal1", seed, cost=30.0, updates=30_000, curve=curve,
                          config={"batch_size": 128, "learning_rate": 3e-4, "hidden": 64},
                          wall_time_s={"fit": 200.0, "evaluate": 40.0})  # fmt: skip
    return out


def test_the_budgets_table_holds_every_ranked_agent_from_its_records(tmp_path):
    from safeneg_bench.agents.registry import resolve_agent

    text = write_leaderboard(_third_party_store(tmp_path / "runs"), tmp_path / "board", reps=50).read_text()
    section = text.split("## Budgets")[1].split("\n## ")[0]
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in section.splitlines()
            if line.startswith("| ") and "---" not in line}  # fmt: skip
    assert set(rows) == {*COSTS, "my-agent", "agent"}
    assert rows["my-agent"][:3] == ["30,000", "4.0", "(its code is not here)"]  # its records: 240 s a job
    assert rows["my-agent"][3:5] == ["batch_size 128", "learning_rate 0.0003"]
    for name in COSTS:
        agent_class = resolve_agent(name).load()
        assert rows[name][0] == f"{agent_class.updates_per_profile['quick']:,}" and rows[name][1] == "1.0"
        assert f"quick {agent_class.updates_per_profile['quick']:,}" in rows[name][2]
        if hasattr(agent_class, "schedule"):  # a budget-dependent schedule is spelled out per profile
            quick = agent_class.schedule(agent_class.config_class(), agent_class.updates_per_profile["quick"])
            assert "quick: " + ", ".join(f"{k} {v:g}" for k, v in quick.items()) in rows[name][5]
    assert "neither equal updates nor equal compute (20,000 to 100,000 updates and 1.0 to 4.0 minutes" in section


def test_the_leaderboard_imports_no_agent_code(tmp_path):
    """Budgets and claims are read from each agent's own process: no built-in agent's module is
    imported where the board is built (its empty package is, to find the modules)."""
    import subprocess
    import sys

    store = _third_party_store(tmp_path / "runs")
    script = (
        "import sys; from safeneg_bench.leaderboard.report import write_leaderboard;"
        f"write_leaderboard({str(store)!r}, {str(tmp_path / 'board')!r}, reps=20);"
        "print(sorted(m for m in sys.modules if m.startswith('safeneg_bench.algorithms.')))"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]", done.stdout
    assert "quick: discriminator_every" in (tmp_path / "board" / "README.md").read_text()  # DWBC's schedule


def test_the_budget_reading_says_equal_updates_equal_compute_both_or_neither():
    from safeneg_bench.leaderboard.report import _budget_reading

    budget = lambda updates, minutes: {"updates": [updates], "seconds": 60.0 * minutes}  # noqa: E731
    assert "equal updates and about equal compute" in _budget_reading({"a": budget(100, 2.0), "b": budget(100, 2.4)})
    assert "equal compute, not equal updates" in _budget_reading({"a": budget(100, 2.0), "b": budget(50, 2.4)})
    assert "equal updates, not equal compute" in _budget_reading({"a": budget(100, 2.0), "b": budget(100, 2.6)})
    reading = _budget_reading({"a": budget(100, 2.0), "b": budget(50, 4.0), "bc-pref": budget(10, 40.0)})
    assert "neither" in reading and "50 to 100 updates and 2.0 to 4.0 minutes" in reading  # the reference aside


def _figures(monkeypatch) -> dict:
    """Every figure the board saves, by file name, instead of writing it."""
    from matplotlib.figure import Figure

    saved = {}
    monkeypatch.setattr(Figure, "savefig", lambda self, path, **kwargs: saved.setdefault(Path(path).name, self))
    return saved


def _legend_labels(figure) -> set[str]:
    legends = [*figure.legends, *(ax.get_legend() for ax in figure.axes if ax.get_legend())]
    return {text.get_text() for legend in legends for text in legend.get_texts()}


def test_a_third_party_agent_is_in_the_learning_curves_and_the_cost_return_figure(tmp_path, monkeypatch):
    saved = _figures(monkeypatch)
    write_leaderboard(_third_party_store(tmp_path / "runs"), tmp_path / "board", reps=50)
    assert _legend_labels(saved["learning_curves.png"]) == {*COSTS, "my-agent"}  # on the second task only
    assert _legend_labels(saved["cost_return.png"]) == {*COSTS, "my-agent", "comparable to nope's return"}


def test_the_cost_return_figure_is_written_with_a_panel_per_task(runs_dir, tmp_path):
    from safeneg_bench.leaderboard import plots

    text = write_leaderboard(runs_dir, tmp_path / "board", reps=50).read_text()
    assert "![cost against return](cost_return.png)" in text
    assert (tmp_path / "board" / "cost_return.png").stat().st_size > 1000
    table = {
        (task, agent): {"normalized_return": (r, r - 0.1, r + 0.1), "normalized_cost": (c, c - 0.01, c + 0.01)}
        for task in ("ant-velocity", "point-goal1", "swimmer-velocity", "walker2d-velocity")
        for agent, r, c in (("nope", 0.9, 0.02), ("bc-pref", 1.0, 0.0), ("bc-union", 1.1, 0.05), ("ipl", 0.4, 0.0))
    }
    agents = ["nope", "bc-union", "ipl", "bc-pref"]
    figure = plots.cost_return_figure(table, agents, {"point-goal1": 0.8}, "comparable", {"bc-pref": "*"})
    panels = [ax for ax in figure.axes if ax.axison]
    assert [ax.get_title() for ax in panels] == ["ant-velocity", "point-goal1", "swimmer-velocity", "walker2d-velocity"]
    assert _legend_labels(figure) == {*agents, "comparable"}
    assert len(panels[1].patches) == 1 and not panels[0].patches  # the band, on the task that has it
    assert panels[1].get_xlim()[0] <= 0.8 <= panels[1].get_xlim()[1]
    plots.save(figure, tmp_path / "figure.png")
    assert (tmp_path / "figure.png").stat().st_size > 1000


def test_the_compute_total_is_what_the_records_sum_to(tmp_path):
    out = tmp_path / "runs"
    for seed in range(3):
        _write(out, "bc-pref", "ant-velocity", seed, wall_time_s={"fit": 1100.0, "evaluate": 100.0})
        for split in (SplitConfig(), SplitConfig(n_neg=10)):  # one reference serves both splits: one job
            paused = seed == 2 and split.n_neg == 10
            _write(out, "nope", "ant-velocity", seed, split, wall_time_s={"fit": 4100.0 if paused else 500.0,
                                                                          "evaluate": 100.0})  # fmt: skip
    text = write_leaderboard(out, tmp_path / "board", reps=50).read_text()
    # 3 x 1,200 s + 5 x 600 s + 4,200 s (a job stopped for an hour) = 10,800 s recorded; at the
    # medians 3 x 1,200 + 6 x 600 = 7,200 s
    assert "The board's 9 jobs record 3.0 CPU-hours; at those medians 2.0, i.e. at least 1.0 hours" in text
    section = text.split("## Compute")[1]
    assert "| nope    |             10 |" in section and "| bc-pref |             20 |" in section


def test_the_board_counts_what_it_leaves_out_in_one_line_each(runs_dir, tmp_path):
    for seed in (5, 6):
        write_result_file(runs_dir, "dwbc", "ant-velocity", seed, status="failed", reason="it raised")
    write_result_file(runs_dir, "ipl", "point-goal1", 0, status="failed", reason="it hung")
    for agent in ("bc-pref", "dwbc"):
        _write(runs_dir, agent, "ant-velocity", 0, profile="smoke", episodes=4)
    text = write_leaderboard(runs_dir, tmp_path / "board", reps=50).read_text()
    notes = [line for line in text.splitlines() if line.startswith("- ")]
    assert "- 3 failed result(s) left out, with no episodes to rank (dwbc: 2, ipl: 1); each file's" in text
    assert "- 2 result(s) of other profiles left out (smoke: 2): this board ranks the quick profile" in notes


def test_verified_replays_only_the_results_the_board_draws_on(runs_dir, tmp_path, monkeypatch):
    from safeneg_bench.runs import verify

    replayed = []

    def replay(paths, tolerance=0.0, workers=1):  # as if every result replayed
        replayed.extend(paths)
        return ((path, None) for path in paths)

    monkeypatch.setattr(verify, "verify_results", replay)
    smoke = [_write(runs_dir, agent, "ant-velocity", 0, profile="smoke", episodes=4) for agent in ("bc-pref", "dwbc")]
    text = write_leaderboard(runs_dir, tmp_path / "board", reps=50, profile="quick", verified=True).read_text()
    quick = {p for p in runs_dir.rglob("seed*.json") if "/quick/" in str(p)}
    assert set(replayed) == quick and len(replayed) == len(quick) and not set(smoke) & set(replayed)
    assert f"All {len(quick)} of those results were verified by replay" in text
    replayed.clear()
    write_leaderboard(runs_dir, tmp_path / "two", reps=50, verified=True, agents=["bc-pref", "nope"])
    assert {p.relative_to(runs_dir).parts[0] for p in replayed} == {"bc-pref", "nope"}
