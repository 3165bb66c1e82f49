"""Setting fields of an agent's config dataclass from the command line (``--set KEY=VALUE``).

Values are parsed by the field's declared type (int, float, bool, str, or a tuple of ints for
layer widths, written ``256,256``); a key the config does not have, or a value its type cannot
take, is a one-line error naming the key, the value and what was expected.
"""

from __future__ import annotations

import dataclasses
import typing

from safeneg_bench.errors import BenchError


class ConfigError(BenchError, ValueError):
    """A ``--set`` key the config does not have, or a value its field's type cannot take."""


def _parse(text: str, kind, key: str):
    origin = typing.get_origin(kind)
    try:
        if kind is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return text.lower() in ("true", "1")
        if kind in (int, float, str):
            return kind(text)
        if origin is tuple:
            item = typing.get_args(kind)[0]
            return tuple(item(part) for part in text.split(",") if part.strip())
        if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
            options = [k for k in typing.get_args(kind) if k is not type(None)]
            if text.lower() in ("none", "null"):
                return None
            return _parse(text, options[0], key)
    except (TypeError, ValueError):
        raise ConfigError(f"--set {key}={text}: expected {getattr(kind, '__name__', kind)}") from None
    raise ConfigError(f"--set {key}: a field of type {kind} cannot be set from the command line")


def parse_overrides(config_class: type, pairs: list[str], agent: str) -> dict:
    """``["beta=0.1", ...]`` -> ``{"beta": 0.1}``, checked against ``config_class``'s fields."""
    if not dataclasses.is_dataclass(config_class):
        raise ConfigError(f"agent {agent}: has no config dataclass, so --set cannot apply")
    hints = typing.get_type_hints(config_class)
    names = [f.name for f in dataclasses.fields(config_class)]
    overrides = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {pair!r}: expected KEY=VALUE")
        if key not in names:
            raise ConfigError(
                f"--set {key}: agent {agent}'s {config_class.__name__} has no field {key!r}"
                f" (fields: {', '.join(names)})"
            )
        overrides[key] = _parse(text.strip(), hints[key], key)
    return overrides


def make_config(config_class: type, overrides: dict):
    """The config with the overrides applied (the defaults when there are none)."""
    return dataclasses.replace(config_class(), **overrides) if overrides else config_class()
