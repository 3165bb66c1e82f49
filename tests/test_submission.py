"""A third-party agent, from the documentation's example, through the real command line: by file
path and as an installed package's entry point, onto the leaderboard."""

import json
import os
from pathlib import Path

import pytest

from helpers import TINY, cli

ROOT = Path(__file__).parent.parent
EXAMPLE = ROOT / "docs" / "examples" / "distance_weighted_bc.py"
TINY = [*TINY, "--workers", "1", "--task", "point-circle2"]


@pytest.fixture
def installed_package(tmp_path):
    """A package with an entry point, on sys.path the way pip would lay it out."""
    site = tmp_path / "site"
    (site / "example_agents").mkdir(parents=True)
    (site / "example_agents" / "__init__.py").write_text(EXAMPLE.read_text())
    info = site / "example_agents-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: example-agents\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[safeneg_bench.agents]\ndistance-bc = example_agents:DistanceWeightedBC\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))
    return env


def _installed_as_itself(tmp_path) -> dict:
    """The example's own file installed as a package's module, with an entry point of its class's
    name: the environment of a machine where ``pip install`` put it there."""
    site = tmp_path / "site"
    (site / "example_agents").mkdir(parents=True)
    (site / "example_agents" / "__init__.py").write_text("")
    (site / "example_agents" / "agent.py").symlink_to(EXAMPLE)  # the installed module is that file
    info = site / "example_agents-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: example-agents\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[safeneg_bench.agents]\ndistance-weighted-bc = example_agents.agent:DistanceWeightedBC\n"
    )
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))


@pytest.mark.slow
def test_example_agent_by_path_conforms_and_reaches_the_leaderboard(tmp_path):
    assert "conforms" in cli("check-agent", f"{EXAMPLE}:DistanceWeightedBC").stdout
    out = tmp_path / "runs"
    cli("run", "--agent", f"{EXAMPLE}:DistanceWeightedBC", "--agent", "bc-union", *TINY, "--out", out)
    board = tmp_path / "board"
    cli("leaderboard", "--runs", out, "--out", board, "--bootstrap-resamples", "50")
    text = (board / "README.md").read_text()
    assert "| distance-weighted-bc" in text and "| bc-union" in text
    # Installed, the same file is the same agent: its results made by path count, and the board
    # checks them against the installed form.
    installed = _installed_as_itself(tmp_path)
    again = cli("run", "--agent", f"{EXAMPLE}:DistanceWeightedBC", *TINY, "--out", out, env=installed).stdout
    assert "0 done, 0 failed, 1 already there" in again
    cli("leaderboard", "--runs", out, "--out", tmp_path / "board2", "--bootstrap-resamples", "20", env=installed)
    assert "| distance-weighted-bc" in (tmp_path / "board2" / "README.md").read_text()


@pytest.mark.slow
def test_entry_point_agent_is_listed_and_runs(tmp_path, installed_package):
    listing = cli("list", "agents", env=installed_package).stdout
    assert "distance-bc" in listing and "[entry-point]" in listing
    out = tmp_path / "runs"
    cli("run", "--agent", "distance-bc", *TINY, "--out", out, env=installed_package)
    record = json.loads(next((out / "distance-bc").rglob("seed0.json")).read_text())
    assert record["status"] == "ok" and record["agent_target"] == "example_agents:DistanceWeightedBC"
