"""The package's modules are cut along the data's path, in layers, lowest first:

    base < tasks < data < agents < evaluation < runs < leaderboard < cli

A module may import from its own layer or a lower one, never from a higher one, and no modules
import each other in a cycle. Every import counts, the ones inside functions too: moving an
import into a function hides it from the import graph at load time, not from the design.

``base`` is what every layer uses and that knows nothing of the benchmark's steps: the package
itself, its errors, the progress bar, how processes start (``processes``) and how a dataclass's
fields become command-line options (``options``). ``profiles`` is of
the agents layer: its budgets are part of the agent protocol (``agents.protocol`` exports them).
The built-in agents (``algorithms/``, installed as ``safeneg_bench.algorithms``) are agents too.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "safeneg_bench"
LAYERS = ("base", "tasks", "data", "agents", "evaluation", "runs", "leaderboard", "cli")
# The layer of each module outside the layers' packages.
TOP_LEVEL = {
    PACKAGE: "base",
    f"{PACKAGE}.errors": "base",
    f"{PACKAGE}.progress": "base",
    f"{PACKAGE}.processes": "base",
    f"{PACKAGE}.options": "base",
    f"{PACKAGE}.profiles": "agents",
    f"{PACKAGE}.cli": "cli",
}
PACKAGE_LAYERS = {layer: layer for layer in LAYERS} | {"algorithms": "agents"}


def _module_files() -> dict[str, Path]:
    """Every module of the package, by dotted name: the package's folder, and the built-in
    agents' folder where the package installs it (``safeneg_bench/algorithms`` may be a link to
    it, or missing, in a checkout)."""
    files = {}
    for folder, prefix in ((ROOT / PACKAGE, PACKAGE), (ROOT / "algorithms", f"{PACKAGE}.algorithms")):
        for where, subfolders, names in os.walk(folder):  # links to folders are not followed
            subfolders[:] = sorted(s for s in subfolders if s != "__pycache__")
            parts = Path(where).relative_to(folder).parts
            for name in sorted(n for n in names if n.endswith(".py")):
                stem = name.removesuffix(".py")
                dotted = ".".join((prefix, *parts) if stem == "__init__" else (prefix, *parts, stem))
                files[dotted] = Path(where) / name
    return files


def imports_of(module: str, source: str, is_package: bool, known: set[str]) -> list[tuple[int, str]]:
    """(line, imported module) for every import of one of ``known`` in ``source``, wherever it
    stands (module level, inside a function or a class, under ``if TYPE_CHECKING``). ``from P
    import name`` imports the module ``P.name`` when there is one, else the module ``P``."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module
            for alias in node.names:
                submodule = f"{origin}.{alias.name}"
                found.append((node.lineno, submodule if submodule in known else origin))
    return [(line, name) for line, name in found if name in known]


def layer_of(module: str) -> str:
    if module in TOP_LEVEL:
        return TOP_LEVEL[module]
    return PACKAGE_LAYERS[module.split(".")[1]]


def _graph() -> dict[str, list[tuple[int, str]]]:
    files = _module_files()
    known = set(files)
    return {
        module: imports_of(module, path.read_text(), path.name == "__init__.py", known)
        for module, path in files.items()
    }


def _cycles(graph: dict[str, list[tuple[int, str]]]) -> list[list[str]]:
    """The strongly connected components of more than one module, and modules importing
    themselves (Tarjan's algorithm)."""
    edges = {module: sorted({target for _, target in targets}) for module, targets in graph.items()}
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for target in edges[module]:
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in on_stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == module:
                    break
            if len(component) > 1 or module in edges[module]:
                components.append(sorted(component))

    for module in sorted(edges):
        if module not in index:
            visit(module)
    return components


def test_the_checker_sees_imports_inside_functions_and_relative_ones():
    known = {"pkg", "pkg.low", "pkg.low.part", "pkg.high"}
    source = "from . import part\nfrom pkg.high import thing\ndef f():\n    import pkg.high\n    from .part import x\n"
    assert imports_of("pkg.low", source, is_package=True, known=known) == [
        (1, "pkg.low.part"),
        (2, "pkg.high"),
        (4, "pkg.high"),
        (5, "pkg.low.part"),
    ]


def test_every_module_has_a_layer():
    unplaced = []
    for module in _module_files():
        try:
            layer_of(module)
        except KeyError:
            unplaced.append(module)
    assert not unplaced, f"modules of no layer (add them to TOP_LEVEL or PACKAGE_LAYERS): {unplaced}"


def test_no_module_imports_from_a_higher_layer():
    files = _module_files()
    upward = [
        f"{files[module].relative_to(ROOT)}:{line} ({layer_of(module)}) imports {target} ({layer_of(target)})"
        for module, targets in _graph().items()
        for line, target in targets
        if LAYERS.index(layer_of(target)) > LAYERS.index(layer_of(module))
    ]
    assert not upward, "imports from a higher layer:\n" + "\n".join(upward)


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, "modules that import each other:\n" + "\n".join(", ".join(c) for c in cycles)
