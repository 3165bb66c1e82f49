"""Command-line options declared as dataclass fields (CleanRL's dataclass-as-CLI): a field made
with :func:`option` carries its flag, help and argparse settings, :func:`add_arguments` adds a
dataclass's options to a parser and :func:`from_arguments` builds the dataclass from what was
parsed. The argparse types here check a value where it is typed, in one line."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import field


def count(minimum: int):
    """An argparse type: an integer of at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below the minimum of {minimum}")
        return value

    return parse


def fraction(text: str) -> float:
    """An argparse type: a number strictly between 0 and 1."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{value} is not strictly between 0 and 1")
    return value


def nonempty_path(text: str) -> str:
    """An argparse type: a path that is not empty."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    return text


def comma_list(text: str) -> tuple[str, ...]:
    """An argparse type: comma-separated names."""
    return tuple(name for name in text.split(",") if name)


def option(default, help: str, flag: str | None = None, group: str | None = None, **argparse_options):
    """A field that is also a command-line option: ``flag`` (default ``--field-name``; a flag
    without a leading ``-`` is a positional argument of the field's name) in the argument group
    ``group``, with this help; the rest goes to ``add_argument`` as it is. A repeatable option
    (``action="append"``) or a positional of several values is a tuple of what was given."""
    meta = dict(help=help, flag=flag, group=group, options=argparse_options)
    return field(default=default, metadata={"cli": meta})


def add_arguments(parser: argparse.ArgumentParser, spec: type) -> None:
    """The options of a dataclass's fields; a default that the help does not name is appended."""
    groups: dict[str | None, argparse._ActionsContainer] = {None: parser}
    for f in dataclasses.fields(spec):
        if "cli" not in f.metadata:
            continue
        meta = f.metadata["cli"]
        if meta["group"] not in groups:
            groups[meta["group"]] = parser.add_argument_group(meta["group"])
        options = dict(meta["options"])
        shown = f.default is not None and f.default is not False and f.default != () and "default" not in meta["help"]
        help = f"{meta['help']} (default {f.default})" if shown else meta["help"]
        if options.get("action") != "store_true":
            options.setdefault("default", None if options.get("action") == "append" else f.default)
        flag = meta["flag"] or "--" + f.name.replace("_", "-")
        if not flag.startswith("-"):  # positional: argparse names it by its dest
            groups[meta["group"]].add_argument(f.name, help=help, **options)
            continue
        if "choices" not in options and options.get("action") != "store_true":
            options.setdefault("metavar", flag.removeprefix("--").replace("-", "_").upper())  # as argparse names it
        groups[meta["group"]].add_argument(flag, dest=f.name, help=help, **options)


def from_arguments(spec: type, args: argparse.Namespace):
    """The dataclass ``spec`` with the fields ``args`` gives (repeated options as tuples)."""
    values = {}
    for f in dataclasses.fields(spec):
        if "cli" in f.metadata:
            value = getattr(args, f.name)
            if f.metadata["cli"]["options"].get("action") == "append":
                value = tuple(value or ())
            values[f.name] = tuple(value) if isinstance(value, list) else value
    return spec(**values)
