"""Importing an agent's class from its target: ``package.module:attr`` or ``path/to/file.py:attr``.

The registry (:mod:`safeneg_bench.agents.registry`) names targets and the agent's process
(:mod:`safeneg_bench.agents.process`) imports the class it serves; both use this module, so that
neither imports the other to load a class. The harness imports agent code only in an agent's
process, and its own built-in agents.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import sys
from pathlib import Path

from safeneg_bench.errors import BenchError


class UnknownAgentError(BenchError, LookupError):
    pass


def load_class(target: str, name: str, from_file: bool) -> type:
    """The class ``target`` names, imported from a file (``from_file``) or a module; ``name`` is
    the agent's, for the one-line error."""
    where, _, attr = target.rpartition(":")
    try:
        module = _import_file(Path(where)) if from_file else importlib.import_module(where)
    except ImportError as err:
        raise UnknownAgentError(f"agent {name!r}: cannot import {where!r} ({err})") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise UnknownAgentError(f"agent {name!r}: {where!r} has no attribute {attr!r}") from None


def load_target(target: str) -> type:
    """The class a ``module:attr`` or ``file.py:attr`` target names (imports it)."""
    return load_class(target, target, from_file=target.rpartition(":")[0].endswith(".py"))


@functools.cache
def _import_file(path: Path):
    if not path.is_file():
        raise UnknownAgentError(f"agent file {str(path)!r} does not exist")
    name = f"safeneg_user_agent_{abs(hash(str(path.resolve())))}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up by name
    spec.loader.exec_module(module)
    return module
