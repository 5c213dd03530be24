"""The layers of spinefuse, written down once and enforced over the import graph.

`LAYERS` lists the parts of the package from the top (the CLI) down. A module may import from its own part
and from the parts of lower layers; parts sharing a layer are independent of each other. Every import
counts: at module level, inside functions and under ``TYPE_CHECKING``. No import cycle, between parts or
inside one, and no module of the package or the CLI longer than `MAX_LINES`.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

LAYERS: tuple[tuple[str, ...], ...] = (
    ("cli",),
    ("reproduce",),
    ("figures",),
    ("facet",),
    ("studies",),
    ("train",),
    ("robot",),
    ("cohort", "label", "replay"),
    ("report",),
    ("analyze",),
    ("results",),
    ("evaluate",),
    ("fusion",),
    ("signals",),
    ("models", "sim"),
    ("levels",),
    ("io",),
    # The shared ground: errors, logging, configs, constants of the paper, small utilities.
    (
        "arrays",
        "checks",
        "config",
        "errors",
        "fsutil",
        "imports",
        "log",
        "notice",
        "paper",
        "progress",
        "protocol",
        "schema",
        "table",
        "versions",
        "__init__",
    ),
)
"""Top to bottom. A part is a subpackage or a module directly under `spinefuse/`; `cli` is the front end."""

GROUND = LAYERS[-1]
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    found = {}
    for base, package in (("spinefuse", "spinefuse"), ("cli", "spinefuse_cli")):
        for path in sorted((ROOT / base).rglob("*.py")):
            parts = [package, *path.relative_to(ROOT / base).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module of ours that `name` (a module or a name in one) lives in, or None."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imported(module: str, path: Path) -> Iterator[tuple[str, int]]:
    """(our module imported, line) for every import statement of `path`, wherever it stands."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            targets = [f"{source}.{alias.name}" for alias in node.names] + [source]
        else:
            continue
        for target in targets:
            found = _resolve(target)
            if found is not None and found != module:
                yield found, node.lineno


def _graph() -> dict[str, dict[str, int]]:
    return {m: dict(_imported(m, p)) for m, p in MODULES.items()}


def part_of(module: str) -> str:
    """The part of `LAYERS` a module belongs to."""
    if module.startswith("spinefuse_cli"):
        return "cli"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


RANK = {part: len(LAYERS) - i for i, layer in enumerate(LAYERS) for part in layer}


def test_every_part_has_a_layer() -> None:
    assert sorted({part_of(m) for m in MODULES} - set(RANK)) == []


def test_imports_run_down_the_layers() -> None:
    upward = []
    for module, imports in _graph().items():
        here = part_of(module)
        for target, line in imports.items():
            there = part_of(target)
            if here == there or (here in GROUND and there in GROUND):
                continue
            if RANK[there] >= RANK[here]:
                upward.append(
                    f"{MODULES[module].relative_to(ROOT)}:{line} imports {target} ({here} → {there})"
                )
    assert upward == []


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(graph[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def test_no_import_cycle() -> None:
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_cycles() -> None:
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}, "e": {}}
    assert _cycles(graph) == [["a", "b", "c"]]


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_is_too_long(module: str) -> None:
    lines = MODULES[module].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_LINES, f"{MODULES[module].relative_to(ROOT)}: {lines} lines > {MAX_LINES}"
