"""The errors the command line prints as one line (exit status 2): bad input, named with what was
expected. Anything else is a bug and keeps its traceback."""

from __future__ import annotations


class BenchError(Exception):
    """An error in what the user gave (a name, a value, a file) or in what an agent did."""


class InputError(BenchError, ValueError):
    """A value that is not one of those expected."""


def check_count(what: str, value, minimum: int = 1) -> int:
    """``value`` if it is an integer of at least ``minimum``, else a one-line :class:`InputError`
    (so that 0 or -1 given through the Python API never falls back to a default or reaches numpy)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{what}={value!r}, expected an integer of at least {minimum}")
    return value
