"""Layout of ``ctendo_cli.vision``: small modules, an acyclic import graph, and inference code
that never imports training code.

Every ``import`` and ``from ... import`` counts, also those inside functions and under
``TYPE_CHECKING``: a lazy import hides a cycle from the interpreter, not from a reader.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ctendo_cli.vision

PACKAGE = "ctendo_cli.vision"
ROOT = Path(ctendo_cli.vision.__file__).resolve().parent
MAX_LINES = 600


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((PACKAGE, *parts))


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """Absolute names an import node may load: the module, and for ``from X import y`` also
    ``X.y`` (a submodule, where it is one)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = module.split(".") if is_package else module.split(".")[:-1]
        pkg = pkg[: len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([base] if base else []))
    return [base] + [f"{base}.{a.name}" for a in node.names]


def import_graph() -> dict[str, set[str]]:
    """``{module: modules of ctendo_cli.vision it imports}`` over every module of the package
    (the package's ``__init__`` is not an edge target: importing a submodule loads it anyway)."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in _imported(node, name, path.name == "__init__.py"):
                    # "a.b.c" may name an attribute of module "a.b": the longest module prefix.
                    parts = target.split(".")
                    for k in range(len(parts), 0, -1):
                        cand = ".".join(parts[:k])
                        if cand in mods:
                            if cand != PACKAGE and cand != name:
                                deps.add(cand)
                            break
        graph[name] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)) is not None:
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)) is not None:
            return found
    return None


def _short(name: str) -> str:
    return name[len(PACKAGE) + 1:] or "__init__"


def test_the_graph_is_read():
    """The parser sees the package's imports (a guard against a vacuous pass)."""
    g = import_graph()
    assert f"{PACKAGE}.detector" in g
    assert f"{PACKAGE}.classic" in g[f"{PACKAGE}.detector"]
    # Imports inside functions count: the learned factory loads its segmenter lazily.
    assert f"{PACKAGE}.learned" in g[f"{PACKAGE}.detector"]
    assert f"{PACKAGE}.tip_refiner" in g[f"{PACKAGE}.learned"]  # under TYPE_CHECKING


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_import_graph_is_acyclic():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(_short(n) for n in cycle)


def test_inference_never_imports_training():
    bad = [f"{_short(a)} -> {_short(b)}" for a, deps in sorted(import_graph().items())
           for b in sorted(deps) if "train" not in _short(a) and "train" in _short(b)]
    assert not bad, "inference modules import training modules: " + ", ".join(bad)


@pytest.mark.parametrize("name", sorted(_modules()), ids=_short)
def test_modules_are_small(name):
    n = len(_modules()[name].read_text().splitlines())
    assert n <= MAX_LINES, f"{_short(name)} has {n} lines (at most {MAX_LINES})"
