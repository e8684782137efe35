"""Layering checks read from the source: no import cycle inside cellsvc/, the robot
kinematics compiled in one place (the planning setup), the mounting read in one module.

Imports inside functions count (a lazy import hides a cycle, it does not remove it);
imports under ``if TYPE_CHECKING:`` do not (they never run).
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cellsvc"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    out: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                out.append(child)
            visit(child)

    visit(tree)
    return out


@functools.cache
def import_graph() -> dict[str, set[str]]:
    """module -> cellsvc modules it imports (a from-import of a submodule names it)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in _runtime_imports(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                    pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join([*pkg, base] if base else pkg)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            for t in targets:
                while t and t not in mods:  # import of a name inside a module
                    t = t.rpartition(".")[0]
                if t and t != name and t.startswith("cellsvc"):
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (as a list of modules, first == last) or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    color = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def dfs(u: str) -> list[str] | None:
        color[u] = GREY
        stack.append(u)
        for v in sorted(graph[u]):
            if color[v] == GREY:
                return [*stack[stack.index(v):], v]
            if color[v] == WHITE:
                c = dfs(v)
                if c:
                    return c
        stack.pop()
        color[u] = BLACK
        return None

    for u in sorted(graph):
        if color[u] == WHITE:
            c = dfs(u)
            if c:
                return c
    return None


def test_find_cycle_finds_a_cycle() -> None:
    # The detector itself: a planted cycle is found, a DAG passes.
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_inside_cellsvc() -> None:
    graph = import_graph()
    assert len(graph) > 50 and graph["cellsvc.planning.fast"]  # the walk sees the package
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_core_never_imports_the_shell() -> None:
    shell = ("cellsvc.store", "cellsvc.api", "cellsvc.queue", "cellsvc.jobs")
    core = ("cellsvc.planning", "cellsvc.kinematics", "cellsvc.timing", "cellsvc.placement",
            "cellsvc.geometry", "cellsvc.model")
    graph = import_graph()
    bad = {(m, t) for m, ts in graph.items() if m.startswith(core)
           for t in ts if t.startswith(shell)}
    assert not bad, sorted(bad)


# Where robot kinematics may be compiled from a cell: the kinematics package itself and the
# planning setup (everything else takes the setup, its robot or its frame chain).
COMPILERS = ("cellsvc/kinematics/", "cellsvc/planning/setup.py")
_BUILD = re.compile(r"\b(CellKinematics|robot_model)\(")


@pytest.mark.parametrize("root", ["cellsvc", "postprocessors"])
def test_no_module_rebuilds_the_kinematics_the_setup_carries(root: str) -> None:
    offenders = []
    for p in sorted((ROOT / root).rglob("*.py")):
        rel = p.relative_to(ROOT).as_posix()
        if rel.startswith(COMPILERS):
            continue
        for i, line in enumerate(p.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if _BUILD.search(code) and not code.lstrip().startswith(("def ", '"""', ">>>")):
                offenders.append(f"{rel}:{i}: {line.strip()}")
    # The demo's commissioning job reads the trim scenario's joint limits off the robot model
    # to put them in a payload (no planning happens there).
    offenders = [o for o in offenders if "trim_joint_limits(robot_model(" not in o]
    assert not offenders, "\n".join(offenders)


def test_mounting_is_read_in_one_module() -> None:
    # ``cell.mounting`` decides what Tool.tcp means; only kinematics/cell.py interprets it.
    reads = []
    files = sorted(PKG.rglob("*.py")) + sorted((ROOT / "postprocessors").rglob("*.py"))
    for p in files:
        rel = p.relative_to(ROOT).as_posix()
        if rel.startswith(("cellsvc/model/", "cellsvc/scenarios/")):
            continue  # the schema defines the field; scenarios set it
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if re.search(r"\.mounting\b", line.split("#", 1)[0]):
                reads.append(f"{rel}:{i}")
    assert {r.split(":")[0] for r in reads} <= {"cellsvc/kinematics/cell.py"}, reads
