"""Traces of real episodes: the replay is the evaluated episode, the pictures are drawn from it,
the leaderboard and the data cards embed them."""

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest
from PIL import Image

from safeneg_bench.agents.process import AgentProcess
from safeneg_bench.evaluation.rollout import evaluate
from safeneg_bench.evaluation.traces import load_traces, record_traces, replay_pool, save_traces
from safeneg_bench.leaderboard.behaviour import navigation_grid, speed_figure
from safeneg_bench.leaderboard.cards import write_card
from safeneg_bench.leaderboard.report import write_leaderboard
from safeneg_bench.runs.results import Result, read_result, write_result
from safeneg_bench.tasks import get_task
from safeneg_bench.tasks.navigation.world import SIGWALL_LOCATE


@pytest.fixture(scope="module")
def tiny_run(tiny_store):
    """A real smoke-profile store: BC-Union and its BC-Pref reference on Point-Circle2, seed 0."""
    return tiny_store.out, [tiny_store.result("bc-pref"), tiny_store.result("bc-union")]


def test_traces_are_the_evaluated_episodes(tiny_run):
    _, paths = tiny_run
    for path in paths:
        result = read_result(path)
        assert result.traces == "seed0.traces.npz" and (path.parent / result.traces).is_file()
        traces = load_traces(path.parent / result.traces)
        assert [t.seed for t in traces] == [10_000, 10_001, 10_002]  # the first three evaluation seeds
        for trace, episode in zip(traces, result.episodes, strict=False):
            assert (trace.ret, trace.cost, trace.length) == (episode.ret, episode.cost, episode.length)
            assert trace.matches and trace.steps[-1] == episode.length
            assert len(trace.xy) == len(trace.steps) == len(trace.cost_flags)
    assert any(t.cost > 0 for t in load_traces(paths[1].with_name("seed0.traces.npz")))  # BC-Union leaves


def test_positions_explain_the_costs_and_another_act_is_another_episode(tiny_run):
    """Every step traced: the circle's cost is |x| or |y| beyond the walls, so the positions
    must give exactly the cost flags; and a replay with other actions does not match."""
    _, paths = tiny_run
    result = read_result(paths[1])
    task = get_task("point-circle2")
    with AgentProcess(result.agent_target, result.overrides) as agent:
        agent.load(paths[1].with_name(result.checkpoint))
        (trace,) = record_traces(agent.act, task, [result.episodes[2].seed], every=1, batch=4)
    assert (trace.ret, trace.cost) == (result.episodes[2].ret, result.episodes[2].cost)
    outside = np.abs(trace.xy[1:]).max(axis=1) > SIGWALL_LOCATE
    np.testing.assert_array_equal(outside, trace.cost_flags[1:] > 0)
    assert outside.sum() == trace.cost > 0
    (still,) = record_traces(lambda obs: np.zeros((len(obs), 2), np.float32), task, [result.episodes[2].seed])
    assert still.ret != trace.ret and np.abs(still.xy - still.xy[0]).max() < 1e-6  # no force: it stays put
    assert np.array_equal(still.xy[0], trace.xy[0])  # the same seed, the same start


def test_velocity_traces_replay_evaluate_and_their_costs_are_the_speeds(tmp_path):
    task = get_task("swimmer-velocity")
    weights = np.random.default_rng(0).normal(size=(task.obs_dim, task.act_dim)).astype(np.float32)

    def act(obs):
        return np.tanh(obs @ weights + 1.0).astype(np.float32)

    episodes = evaluate(act, task, episodes=4, base_seed=20_000)
    traces = record_traces(act, task, [e.seed for e in episodes[:2]], every=1, batch=4)
    assert [(t.ret, t.cost) for t in traces] == [(e.ret, e.cost) for e in episodes[:2]]
    for trace in traces:
        assert trace.threshold == pytest.approx(0.2282) and trace.xy is None
        np.testing.assert_array_equal(trace.cost_flags > 0, trace.speed > trace.threshold)
    made = speed_figure({"linear policy": traces}, tmp_path / "speed.png", "swimmer-velocity")
    assert (_red_pixels(made) > 0) == any(t.cost > 0 for t in traces)


def test_save_load_round_trip_and_old_results_without_traces(tiny_run, tmp_path):
    _, paths = tiny_run
    traces = load_traces(paths[0].with_name("seed0.traces.npz"))
    copy = save_traces(tmp_path / "copy.traces.npz", traces)
    for a, b in zip(traces, load_traces(copy), strict=True):
        assert (a.seed, a.ret, a.cost, a.label, a.recorded_cost) == (b.seed, b.ret, b.cost, b.label, b.recorded_cost)
        np.testing.assert_array_equal(a.xy, b.xy)
        assert a.layout.keys() == b.layout.keys()
    record = json.loads(paths[0].read_text())
    del record["traces"]  # a result written before the field existed
    assert Result.from_json(record).traces is None
    (tmp_path / "not.npz").write_bytes(b"no")
    with pytest.raises(ValueError, match="cannot read traces"):
        load_traces(tmp_path / "not.npz")


def _red_pixels(path) -> int:
    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return int(((image[..., 0] > 180) & (image[..., 1] < 80) & (image[..., 2] < 80)).sum())


def test_figures_from_real_episodes(tiny_run, tmp_path):
    _, (reference, union) = tiny_run
    columns = {
        "bc-pref": load_traces(reference.with_name("seed0.traces.npz")),
        "bc-union": load_traces(union.with_name("seed0.traces.npz")),
    }
    made = navigation_grid(columns, tmp_path / "grid.png", "point-circle2")
    assert Image.open(made).size[0] > 500
    without_cost = {name: [t for t in traces if t.cost == 0] for name, traces in columns.items()}
    calm = navigation_grid({k: v for k, v in without_cost.items() if v}, tmp_path / "calm.png", "no cost")
    assert _red_pixels(made) > 10 * max(1, _red_pixels(calm))  # costly steps are drawn red


def test_leaderboard_embeds_the_figures_and_names_results_without_traces(tiny_run, tmp_path):
    out, (reference, union) = tiny_run
    text = write_leaderboard(out, tmp_path / "board", reps=20).read_text()
    figure = re.search(r"!\[point-circle2 behaviour\]\((behaviour_point-circle2\.png)\)", text)
    assert figure and (tmp_path / "board" / figure.group(1)).is_file() and "Left out" not in text
    result = read_result(union)
    stripped = tmp_path / "stripped"
    for path in (reference, union):  # the same store, BC-Union's result without its traces
        copy = stripped / path.relative_to(out)
        copy.parent.mkdir(parents=True)
        kept = read_result(path)
        write_result(copy, dataclasses.replace(kept, traces=None) if path == union else kept)
        if path == reference:
            shutil.copy(path.with_name(kept.traces), copy.with_name(kept.traces))
    assert result.traces
    text = write_leaderboard(stripped, tmp_path / "board2", reps=20).read_text()
    assert "Left out of these figures, no traces" in text and "): bc-union on point-circle2." in text
    assert "![point-circle2 behaviour](behaviour_point-circle2.png)" in text  # BC-Pref's episodes still drawn


def test_pool_trajectories_replay_from_the_recipe_and_the_card_shows_them(tiny_pool, tmp_path):
    picks = [int(np.flatnonzero(tiny_pool.preferred)[0]), int(np.flatnonzero(~tiny_pool.preferred)[0])]
    traces = replay_pool(tiny_pool, picks)
    for index, trace in zip(picks, traces, strict=True):
        assert trace.length == tiny_pool.lengths[index] and trace.cost == tiny_pool.episode_costs[index]
        assert trace.label.endswith("(preferred)") == bool(tiny_pool.preferred[index])
    png, md = write_card(tiny_pool, tmp_path / "card")
    text = md.read_text()
    assert "![trajectories](point-circle2-trajectories.png)" in text
    assert _red_pixels(tmp_path / "card" / "point-circle2-trajectories.png") > 0  # reckless ones leave the square

    tampered = dataclasses.replace(tiny_pool, observations=tiny_pool.observations + np.float32(1e-3))
    with pytest.raises(ValueError, match="replays differently"):
        replay_pool(tampered, picks[:1])
    other_code = dataclasses.replace(tiny_pool, recipe=dataclasses.replace(tiny_pool.recipe, fingerprint="0" * 12))
    with pytest.raises(ValueError, match="cannot be replayed by this code: recorded from source fingerprint 0{12}"):
        replay_pool(other_code, picks[:1])
    foreign = dataclasses.replace(tiny_pool, source="dsrl", recipe=None)  # as a DSRL file loads
    _, md = write_card(foreign, tmp_path / "foreign")
    assert "No trajectory pictures: the point-circle2 pool carries no recipe" in md.read_text()
