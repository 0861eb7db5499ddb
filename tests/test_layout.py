"""The layout's dependency direction, read from the imports of every module.

The stages are subpackages of :mod:`rcac_companion`; each may import only what its
``__init__`` docstring says. Imports under ``if TYPE_CHECKING:`` are annotations, not
dependencies, and are left out; imports inside functions count (they run).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rcac_companion", "sim")

# stage -> stages it may import ("shared": the top-level modules of rcac_companion)
ALLOWED = {
    "sim": set(),
    "shared": {"sim"},
    "learning": {"shared", "sim"},
    "records": {"shared", "sim"},
    "transfer": {"learning", "records", "shared", "sim"},
    "tuning": {"learning", "transfer", "shared", "sim"},
    "flight": {"learning", "transfer", "records", "shared", "sim"},
    "identification": {"records", "shared", "sim"},
    "cli": {"learning", "transfer", "tuning", "flight", "records", "identification", "shared",
            "sim"},
}
STAGES = {"learning", "transfer", "tuning", "flight", "records", "identification", "cli"}


def module_name(path: Path) -> str:
    """The dotted name of a file under ROOT (a file elsewhere is a top-level module)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts
                 if path.is_relative_to(ROOT) else [path.stem])
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names; ``from a import b`` gives ``a`` and
    ``a.b``), leaving out ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(), filename=str(path))
    annotation_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            annotation_only |= {id(n) for n in ast.walk(node)}
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package.pop()
    found = set()
    for node in ast.walk(tree):
        if id(node) in annotation_only:
            continue
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = package[: len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            found.add(name)
            found |= {f"{name}.{alias.name}" for alias in node.names}
    return found


def stage_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "sim":
        return "sim"
    return parts[1] if len(parts) > 1 and parts[1] in STAGES else "shared"


def import_graph() -> dict[str, set[str]]:
    """Our modules -> the modules of ours they import (a package import counts as its
    ``__init__``)."""
    files = {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    return {m: {i for i in imported_modules(p) if i in files and i != m}
            for m, p in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a list of modules (first repeated last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n not in state and (cycle := visit(n)):
                return cycle
        state[m] = 2
        path.pop()
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


GRAPH = import_graph()


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_module_imports_only_what_its_stage_may(module):
    stage = stage_of(module)
    wrong = sorted(i for i in GRAPH[module]
                   if stage_of(i) != stage and stage_of(i) not in ALLOWED[stage])
    assert not wrong, f"{module} ({stage}) imports {wrong}; {stage} may import {ALLOWED[stage]}"


def test_no_stage_imports_the_cli_and_sim_imports_nothing_of_ours():
    for module, deps in GRAPH.items():
        if stage_of(module) != "cli":
            assert not any(stage_of(d) == "cli" for d in deps), module
        if module.startswith("sim"):
            assert not any(d.startswith("rcac_companion") for d in deps), module


def test_no_import_cycles():
    assert find_cycle(GRAPH) is None, " -> ".join(find_cycle(GRAPH))


def test_the_allowed_stage_graph_has_no_cycles():
    assert find_cycle({k: v - {k} for k, v in ALLOWED.items()}) is None


def test_the_checks_catch_a_planted_import(tmp_path):
    """The reader and the cycle finder on a module that breaks both rules."""
    bad = tmp_path / "bad.py"
    bad.write_text("from typing import TYPE_CHECKING\nimport rcac_companion.cli\n"
                   "if TYPE_CHECKING:\n    import rcac_companion.tuning\n"
                   "def f():\n    from sim import rigid_body\n")
    found = imported_modules(bad) - {"typing", "typing.TYPE_CHECKING"}
    assert found == {"rcac_companion.cli", "sim", "sim.rigid_body"}
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_stage_docstrings_name_what_they_may_import():
    for stage in STAGES - {"cli"}:
        doc = ast.get_docstring(ast.parse((ROOT / "rcac_companion" / stage /
                                           "__init__.py").read_text()))
        assert doc and "May import" in doc, stage
