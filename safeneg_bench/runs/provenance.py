"""Where a result was made: the versions of the packages it ran with, Python's, the platform, the
CPU (torch's kernels, and so the last bits of a training, differ between CPU models) and the
harness's git commit (:func:`provenance`, recorded in every result), and what this package
could have run under (the ranges its metadata allows), which reading a result checks its
provenance against (:func:`safeneg_bench.runs.results.read_result`).
"""

from __future__ import annotations

import platform
import re
import subprocess
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet

from safeneg_bench.data.pool import package_versions

PACKAGES = ("safeneg-bench", "numpy", "numba", "torch", "gymnasium", "mujoco", "scipy", "pandas", "rliable", "h5py")
GIT_COMMIT = re.compile(r"[0-9a-f]{40}(\+dirty)?|unknown")


def _requirement(package: str) -> SpecifierSet:
    """The version range this package's metadata allows for ``package`` (``python``: requires-python)."""
    meta = metadata.metadata("safeneg-bench")
    if package == "python":
        return SpecifierSet(meta.get("Requires-Python") or "")
    for line in metadata.requires("safeneg-bench") or []:
        requirement = Requirement(line)
        if requirement.name == package and not requirement.marker:
            return requirement.specifier
    return SpecifierSet()


# What a result's provenance is checked against (read_result): what this package could have run under.
ALLOWED_PYTHON, ALLOWED_TORCH = _requirement("python"), _requirement("torch")


def git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if commit.returncode != 0:
        return "unknown"
    return commit.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def cpu_model() -> str:
    """The CPU's model name as Linux reports it (``platform.processor()`` is empty there)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def provenance() -> dict:
    return {
        "versions": package_versions(PACKAGES),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "git_commit": git_commit(),
    }
