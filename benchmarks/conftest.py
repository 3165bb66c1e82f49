"""Shared by the benchmarks: a summary that the run prints at its end, after pytest-benchmark's
table (whose columns cannot show extra_info)."""

import pytest

_SUMMARY = pytest.StashKey[list]()


@pytest.fixture
def summary(request) -> list[str]:
    """Lines for the summary at the end of the run."""
    return request.config.stash.setdefault(_SUMMARY, [])


@pytest.hookimpl(trylast=True)  # after pytest-benchmark's table
def pytest_terminal_summary(terminalreporter, config):
    lines = config.stash.get(_SUMMARY, [])
    if lines:
        terminalreporter.section("benchmark summary")
        for line in lines:
            terminalreporter.write_line(line)
