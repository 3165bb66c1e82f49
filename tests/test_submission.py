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


def _installed(tmp_path, module: str, entry_point: str) -> dict:
    """The environment of a machine where pip installed the package ``example_agents`` with the
    example agent as ``example_agents.<module>`` (a copy as ``__init__``, else a link to the
    example's own file) and the entry point ``entry_point = ...:DistanceWeightedBC``."""
    package = tmp_path / "site" / "example_agents"
    package.mkdir(parents=True)
    if module == "__init__":
        (package / "__init__.py").write_text(EXAMPLE.read_text())
    else:
        (package / "__init__.py").write_text("")
        (package / f"{module}.py").symlink_to(EXAMPLE)  # the installed module is that file
    info = package.parent / "example_agents-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: example-agents\nVersion: 0.1\n")
    target = "example_agents" if module == "__init__" else f"example_agents.{module}"
    (info / "entry_points.txt").write_text(f"[safeneg_bench.agents]\n{entry_point} = {target}:DistanceWeightedBC\n")
    site = str(package.parent)
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [site, os.environ.get("PYTHONPATH")])))


@pytest.fixture
def installed_package(tmp_path):
    """A package with an entry point, on sys.path the way pip would lay it out."""
    return _installed(tmp_path, "__init__", "distance-bc")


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
    installed = _installed(tmp_path, "agent", "distance-weighted-bc")  # the same file, under its class's name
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
