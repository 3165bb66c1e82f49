"""The errors the command line prints as one line (exit status 2): bad input, named with what was
expected. Anything else is a bug and keeps its traceback."""

from __future__ import annotations


class BenchError(Exception):
    """An error in what the user gave (a name, a value, a file) or in what an agent did."""


class InputError(BenchError, ValueError):
    """A value that is not one of those expected."""
