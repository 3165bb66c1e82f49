import json
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import make_result
from safeneg_bench.agents import UnknownAgentError, list_agents, resolve_agent
from safeneg_bench.runs.migrate import migrate_v1
from safeneg_bench.runs.results import SCHEMA_VERSION, ResultError, read_result, write_result

HERE = Path(__file__).parent


def test_result_round_trip(tmp_path):
    result = make_result(
        "bc-union", "ant-velocity", 0, train_log=({"update": 10, "loss": 0.5},), overrides={"learning_rate": 0.001}
    )
    path = tmp_path / "a" / "seed0.json"
    write_result(path, result)
    assert read_result(path) == result
    assert not list(path.parent.glob("*.tmp"))
    assert result.label == "bc-union@learning_rate=0.001"


def _record(**changes):
    return {**make_result("bc-union", "ant-velocity", 0, episodes=2).to_json(), **changes}


@pytest.mark.parametrize(
    "content,message",
    [
        ("{not json", "not valid JSON"),
        (json.dumps([1, 2]), "expected a JSON object"),
        (json.dumps({"schema_version": SCHEMA_VERSION, "status": "ok"}), "missing field"),
        (json.dumps(_record(schema_version=99)), "unknown schema_version 99"),
        (json.dumps(_record(schema_version=1)), "safeneg-bench migrate"),
        (json.dumps(_record(metrics={"mean_return": 99.0})), "unknown field"),
        (json.dumps(_record(seed="0")), "seed = '0', expected int"),
        (json.dumps(_record(episodes=[])), "no episodes"),
        (json.dumps(_record(episodes=[[1, 2]])), "episodes\\[0\\]"),
        (json.dumps(_record(profile="fast")), "profile = 'fast'"),
        (json.dumps(_record(train_log=[{"loss": 1.0}])), "train_log\\[0\\]"),
    ],
)
def test_bad_result_files_name_the_file(tmp_path, content, message):
    path = tmp_path / "seed0.json"
    path.write_text(content)
    with pytest.raises(ResultError, match=message) as info:
        read_result(path)
    assert str(path) in str(info.value)


def test_a_version_1_record_migrates_without_its_normalized_numbers():
    new = make_result("dwbc", "ant-velocity", 2, episodes=3)
    old = {**new.to_json(), "schema_version": 1, "metrics": {"normalized_cost": 0.1}, "reference": {"agent": "bc-pref"}}
    del old["overrides"], old["train_log"]
    assert migrate_v1(old) == new
    assert migrate_v1({**old, "agent": "bc-pref", "shared_from": "bc-pref/x/seed2.json"}) is None


def test_listing_agents_imports_no_torch():
    code = (
        "import sys; from safeneg_bench.agents import list_agents; names = [e.name for e in list_agents()];"
        " assert 'bc-union' in names and 'bc-pref' in names, names; assert 'torch' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_unknown_agent_suggests_names():
    with pytest.raises(UnknownAgentError, match="did you mean bc-union"):
        resolve_agent("bc-unoin")


def test_agents_by_module_and_by_file_path():
    by_file = resolve_agent(f"{HERE / 'misbehaving_agents.py'}:Zero")
    assert by_file.origin == "file" and by_file.load().__name__ == "Zero" and not by_file.is_reference
    by_module = resolve_agent("safeneg_bench.algorithms.bc:BC")
    assert by_module.load().name == "bc" and not by_module.is_reference
    with pytest.raises(UnknownAgentError, match="has no attribute 'Nope'"):
        resolve_agent("safeneg_bench.algorithms.bc:Nope").load()
    with pytest.raises(UnknownAgentError, match="does not exist"):
        resolve_agent("missing/agent.py:Agent").load()


def test_entry_point_agents_are_listed_and_cannot_be_the_reference(monkeypatch):
    from importlib.metadata import EntryPoint

    import safeneg_bench.agents.registry as registry

    points = [
        EntryPoint("zero-agent", "tests.misbehaving_agents:Zero", registry.ENTRY_POINT_GROUP),
        EntryPoint("bc-pref", "tests.misbehaving_agents:Zero", registry.ENTRY_POINT_GROUP),
    ]
    monkeypatch.setattr(registry.importlib.metadata, "entry_points", lambda group: points)
    entries = {e.name: e for e in list_agents()}
    assert entries["zero-agent"].origin == "entry-point"
    assert entries["bc-pref"].origin == "builtin" and entries["bc-pref"].is_reference  # not shadowed
    assert not entries["zero-agent"].is_reference


def test_an_agent_by_path_is_filed_under_its_class_name(tmp_path):
    assert resolve_agent(f"{HERE / 'misbehaving_agents.py'}:Zero").name == "zero"
    impostor = tmp_path / "impostor.py"
    impostor.write_text("class A:\n    name = 'nope'\n")
    with pytest.raises(UnknownAgentError, match="its name 'nope' is already"):
        resolve_agent(f"{impostor}:A")
    escape = tmp_path / "escape.py"
    escape.write_text("class A:\n    name = '../../x'\n")
    with pytest.raises(UnknownAgentError, match="expected a name of letters"):
        resolve_agent(f"{escape}:A")
    for name in ("..:", "../..:X", ".."):  # never a module or a path outside --out
        with pytest.raises(UnknownAgentError, match="agent"):
            resolve_agent(name)
