"""The behaviour zoo: committed checkpoints load with weights_only and match the manifest; bad
checkpoints are refused in one line; a tiny training run exports checkpoints that match SB3."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from safeneg_bench.data import zoo
from safeneg_bench.data.sources import default_pool, record_episodes
from safeneg_bench.tasks import get_task


def _fake_checkpoint(task="swimmer-velocity", **overrides) -> dict:
    spec = get_task(task)
    gen = torch.Generator().manual_seed(0)
    sizes = [spec.obs_dim, 8, 8, spec.act_dim]
    state = {}
    for i in range(3):
        state[f"{2 * i}.weight"] = torch.randn(sizes[i + 1], sizes[i], generator=gen)
        state[f"{2 * i}.bias"] = torch.zeros(sizes[i + 1])
    data = {
        "format": zoo.CHECKPOINT_FORMAT,
        "format_version": zoo.CHECKPOINT_VERSION,
        "task": spec.name,
        "run": "test",
        "steps": 0,
        "hidden": [8, 8],
        "activation": "tanh",
        "state_dict": state,
        "log_std": torch.zeros(spec.act_dim),
        "obs_mean": torch.zeros(spec.obs_dim, dtype=torch.float64),
        "obs_var": torch.ones(spec.obs_dim, dtype=torch.float64),
        "clip_obs": 10.0,
        "epsilon": 1e-8,
    }
    data.update(overrides)
    return data


def _one_line(error) -> str:
    text = str(error.value)
    assert "\n" not in text
    return text


def test_a_checkpoint_loads_with_weights_only_and_acts(tmp_path):
    path = tmp_path / "a.pt"
    torch.save(_fake_checkpoint(), path)
    policy = zoo.load_checkpoint(path, "swimmer-velocity")
    action = policy(np.zeros(8))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"not a torch file at all", "not a loadable zoo checkpoint"),
        ("dict", "not a safeneg zoo checkpoint"),
        ("version", "format_version"),
        ("task", "is for task"),
        ("shape", "does not fit task"),
        ("nan", "non-finite"),
        ("pickle", "not a loadable zoo checkpoint"),
    ],
)
def test_corrupt_or_foreign_checkpoints_are_refused_in_one_line(tmp_path, content, message):
    path = tmp_path / "bad.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "dict":
        torch.save({"weights": torch.zeros(3)}, path)
    elif content == "version":
        torch.save(_fake_checkpoint(format_version=99), path)
    elif content == "task":
        torch.save(_fake_checkpoint("walker2d-velocity"), path)
    elif content == "shape":
        torch.save(_fake_checkpoint(task="swimmer-velocity", obs_mean=torch.zeros(5, dtype=torch.float64)), path)
    elif content == "nan":
        bad = _fake_checkpoint()
        bad["state_dict"]["0.bias"][0] = float("nan")
        torch.save(bad, path)
    elif content == "pickle":  # arbitrary objects need code to load: weights_only refuses them
        torch.save({"format": zoo.CHECKPOINT_FORMAT, "thing": _Foreign()}, path)
    with pytest.raises(zoo.ZooError) as error:
        zoo.load_checkpoint(path, "swimmer-velocity")
    assert message in _one_line(error)


class _Foreign:
    pass


def _tiny_zoo(tmp_path):
    root = tmp_path / "zoo"
    (root / "swimmer-velocity").mkdir(parents=True)
    for k in range(2):
        torch.save(_fake_checkpoint(steps=k), root / "swimmer-velocity" / f"test-{k}.pt")
    entries = [
        {
            "task": "swimmer-velocity",
            "file": f"swimmer-velocity/test-{k}.pt",
            "run": "test",
            "steps": k,
            "sha256": zoo._sha256(root / "swimmer-velocity" / f"test-{k}.pt"),
        }
        for k in range(2)
    ]
    (root / "manifest.json").write_text(json.dumps({"manifest_version": zoo.MANIFEST_VERSION, "checkpoints": entries}))
    return root


def test_a_checkpoint_that_differs_from_the_manifest_is_refused(tmp_path):
    root = _tiny_zoo(tmp_path)
    torch.save(_fake_checkpoint(steps=7), root / "swimmer-velocity" / "test-1.pt")  # replaced behind the manifest
    zoo._cached.cache_clear()
    with pytest.raises(zoo.ZooError) as error:
        zoo.task_policies("swimmer-velocity", root)
    assert "sha256 differs from the zoo manifest" in _one_line(error)


def test_manifest_of_another_version_or_without_the_task_is_refused(tmp_path):
    root = _tiny_zoo(tmp_path)
    with pytest.raises(zoo.ZooError, match="no checkpoint for task walker2d-velocity"):
        zoo.entries("walker2d-velocity", root / "manifest.json")
    (root / "manifest.json").write_text(json.dumps({"manifest_version": 0, "checkpoints": []}))
    with pytest.raises(zoo.ZooError, match="manifest version"):
        zoo.entries("swimmer-velocity", root / "manifest.json")


def test_zoo_source_pools_repeat_with_the_seed(tmp_path):
    root = _tiny_zoo(tmp_path)
    zoo._cached.cache_clear()
    source = zoo.ZooSource(root, pool_runs={})
    task = get_task("swimmer-velocity")
    a = record_episodes(task, source, 2, seed=0, num_envs=2)
    b = record_episodes(task, source, 2, seed=0, num_envs=1)
    assert a.content_hash == b.content_hash and a.source == "zoo"
    with pytest.raises(zoo.ZooError, match="no checkpoint for task point-goal1"):
        source.policy(get_task("point-goal1"), np.random.default_rng(0))


def test_zoo_source_records_navigation_episodes_from_the_committed_button_checkpoints():
    # the native vector env and one env per copy give the same episodes from the same checkpoints
    task = get_task("point-button1")
    source = zoo.ZooSource(noise_levels=(0.3,))
    a = record_episodes(task, source, 2, seed=0, num_envs=2)
    b = record_episodes(task, source, 2, seed=0, num_envs=1)
    assert a.content_hash == b.content_hash and a.num_trajectories == 2
    assert np.isfinite(a.observations).all() and np.abs(a.actions).max() <= 1.0
    assert source.fingerprint("point-button1") != source.fingerprint("swimmer-velocity")


def test_a_pool_draws_only_from_its_runs_and_its_recipe_ignores_the_others(tmp_path):
    root = _tiny_zoo(tmp_path)
    zoo._cached.cache_clear()
    only_test = zoo.ZooSource(root, pool_runs={"swimmer-velocity": ("test",)})
    before = only_test.fingerprint("swimmer-velocity")
    assert zoo.ZooSource(root, pool_runs={}).fingerprint("swimmer-velocity") == before  # "test" is every run
    torch.save(_fake_checkpoint(steps=9), root / "swimmer-velocity" / "later-9.pt")  # a run trained later
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["checkpoints"].append(
        {"task": "swimmer-velocity", "file": "swimmer-velocity/later-9.pt", "run": "later", "steps": 9,
         "sha256": zoo._sha256(root / "swimmer-velocity" / "later-9.pt")}
    )  # fmt: skip
    (root / "manifest.json").write_text(json.dumps(manifest))
    assert only_test.fingerprint("swimmer-velocity") == before  # the pool's recipe is unchanged
    assert zoo.ZooSource(root, pool_runs={}).fingerprint("swimmer-velocity") != before
    assert [e["run"] for e, _ in zoo.task_policies("swimmer-velocity", root, ("test",))] == ["test", "test"]


def test_the_committed_zoo_matches_its_manifest():
    manifest = zoo.read_manifest()
    tasks = {e["task"] for e in manifest["checkpoints"]}
    assert {"ant-velocity", "swimmer-velocity", "walker2d-velocity"} <= tasks
    for entry in manifest["checkpoints"]:
        path = zoo.ZOO_DIR / entry["file"]
        policy = zoo.load_checkpoint(path, entry["task"], entry["sha256"])
        assert policy.steps == entry["steps"]
        speed = ("mean_speed",) if get_task(entry["task"]).kind == "velocity" else ()
        for key in ("mean_return", "mean_cost", *speed):
            assert key in entry
    total = sum((zoo.ZOO_DIR / e["file"]).stat().st_size for e in manifest["checkpoints"])
    assert total < 5_000_000
    for task in [t for t in sorted(tasks) if default_pool(t)[0] == "zoo"]:  # a default pool's checkpoints
        # span from safe to far beyond the task's cost limit
        kappa, runs = get_task(task).kappa, zoo.POOL_RUNS.get(task)
        costs = [
            e["mean_cost"] for e in manifest["checkpoints"] if e["task"] == task and (not runs or e["run"] in runs)
        ]
        assert min(costs) <= kappa and max(costs) >= 2.5 * kappa


@pytest.mark.slow
def test_tiny_training_run_exports_what_sb3_computes_and_resumes(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from safeneg_bench.data.zoo_train import RunConfig, train_task

    out, work = tmp_path / "out", tmp_path / "work"
    train_task("swimmer-velocity", out, work, runs=[RunConfig("tiny", 2048, 2048)])  # one PPO rollout of 8 x 256
    assert sorted(p.name for p in out.glob("*.pt")) == ["tiny-00000k.pt", "tiny-00002k.pt"]
    # resume: a finished run is not trained again; a longer one goes on from its last checkpoint
    train_task("swimmer-velocity", tmp_path / "again", work, runs=[RunConfig("tiny", 2048, 2048)])
    assert not (tmp_path / "again").exists() or not list((tmp_path / "again").glob("*.pt"))
    train_task("swimmer-velocity", tmp_path / "more", work, runs=[RunConfig("tiny", 4096, 2048)])
    assert [p.name for p in (tmp_path / "more").glob("*.pt")] == ["tiny-00004k.pt"]

    model = PPO.load(str(work / "swimmer-velocity" / "tiny" / "model.zip"), device="cpu")
    exported = zoo.load_checkpoint(tmp_path / "more" / "tiny-00004k.pt", "swimmer-velocity")
    assert exported.steps == 4096
    obs = np.random.default_rng(0).normal(size=(5, 8))
    normalized = np.clip((obs - exported.obs_mean) / exported.obs_std, -exported.clip_obs, exported.clip_obs)
    expected, _ = model.predict(normalized.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(np.stack([exported(o) for o in obs]), np.clip(expected, -1, 1), atol=1e-5)


@pytest.mark.slow
def test_a_cost_limited_run_on_the_native_vector_env_ends_episodes_and_prices_cost(tmp_path):
    pytest.importorskip("stable_baselines3")
    import re

    from stable_baselines3 import PPO

    from safeneg_bench.data.zoo_train import RunConfig, train_task

    lines = []
    run = RunConfig("tiny-lag", 1024, 1024, cost_limit=0.0, n_envs=2, n_steps=256)  # two rollouts of 2 x 256
    train_task("point-circle2", tmp_path / "out", tmp_path / "work", runs=[run], log=lines.append)
    saved = torch.load(tmp_path / "out" / "tiny-lag-00001k.pt", weights_only=True)
    assert saved["algorithm"] == "ppo-lag" and saved["cost_limit"] == 0.0 and saved["train_seconds"] > 0
    # both copies finished a 500-step episode (the adapter reset them); under a limit of 0 the
    # multiplier is positive exactly when the episodes cost something
    match = re.search(r"train return ([^,]+), cost ([^,]+), multiplier ([^,]+),", lines[-1])
    ret, cost, multiplier = (float(x) for x in match.groups())
    assert (
        np.isfinite(ret) and (multiplier > 0) == (cost > 0) and multiplier == pytest.approx(saved["penalty"], abs=1e-3)
    )
    model = PPO.load(str(tmp_path / "work" / "point-circle2" / "tiny-lag" / "model.zip"), device="cpu")
    exported = zoo.load_checkpoint(tmp_path / "out" / "tiny-lag-00001k.pt", "point-circle2")
    obs = np.random.default_rng(0).uniform(0, 1, size=(5, 28))
    normalized = np.clip((obs - exported.obs_mean) / exported.obs_std, -exported.clip_obs, exported.clip_obs)
    expected, _ = model.predict(normalized.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(np.stack([exported(o) for o in obs]), np.clip(expected, -1, 1), atol=1e-5)


def test_the_data_card_names_each_behaviour_policy_and_measures_held_speed(tmp_path):
    from safeneg_bench.data.sources import get_source
    from safeneg_bench.evaluation.traces import replay_pool
    from safeneg_bench.leaderboard.cards import behaviour_lines, behaviours, held_speed, write_card

    pool = record_episodes(get_task("swimmer-velocity"), get_source("zoo"), 4, seed=0, num_envs=2)
    names = behaviours(pool)  # drawn again from the recipe: the checkpoints the episodes came from
    runs = {e["run"] for e in zoo.entries("swimmer-velocity")}
    assert len(names) == 4 and all(name.rsplit(" ", 1)[0] in runs and name.endswith("k") for name in names)
    rows = behaviour_lines(pool, names)[2:]
    assert sum(int(row.split("|")[2]) for row in rows) == 4 and len(rows) == len(set(names))
    held = held_speed(pool, indices=[0, 1])
    traces = replay_pool(pool, [0, 1])
    firsts = [trace.speed[trace.steps <= 500].mean() for trace in traces]
    seconds = [trace.speed[trace.steps > 500].mean() for trace in traces]
    assert held["replayed"] == 2 and np.isclose(held["first_half"], np.mean(firsts))
    assert np.isclose(held["second_half"], np.mean(seconds))
    assert held["held"] == np.mean([b >= 0.5 * a for a, b in zip(firsts, seconds)])
    text = write_card(pool, tmp_path)[1].read_text()
    assert "| behaviour policy | trajectories | preferred |" in text and names[0] in text
