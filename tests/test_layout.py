"""The package's layout: no import cycles, counting imports inside functions too.

Reference: the import graph read from the installed package's source with ``ast`` (every
``import`` / ``from ... import`` at any depth, relative ones resolved, and the implicit
import of each target's parent packages), searched for a cycle by depth-first search.
"""

from __future__ import annotations

import ast
import pathlib

import eittrack_rs

ROOT = pathlib.Path(eittrack_rs.__file__).parent
PKG = "eittrack_rs"


def _modules(root: pathlib.Path) -> dict[str, pathlib.Path]:
    mods = {}
    for path in root.rglob("*.py"):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join([PKG, *parts])] = path
    return mods


def _is_package(name: str, mods: dict) -> bool:
    return name in mods and mods[name].name == "__init__.py"


def _edges(name: str, path: pathlib.Path, mods: dict) -> set[str]:
    package = name if _is_package(name, mods) else name.rsplit(".", 1)[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                targets.add(sub if sub in mods else mod)
    out = set()
    for t in targets:
        if not t.startswith(PKG):
            continue
        parts = t.split(".")
        for k in range(1, len(parts) + 1):
            parent = ".".join(parts[:k])
            # The importer's own ancestors are already initialising: no edge to them.
            if parent in mods and not (name == parent or name.startswith(parent + ".")):
                out.add(parent)
    return out


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def _graph(root: pathlib.Path) -> dict[str, set[str]]:
    mods = _modules(root)
    return {n: _edges(n, p, mods) for n, p in mods.items()}


def test_no_import_cycles():
    graph = _graph(ROOT)
    assert "eittrack_rs.model.mesh" in graph["eittrack_rs.track.hmm"], "graph not read"
    cycle = _find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_cycle_detection_sees_a_planted_cycle(tmp_path):
    """The check above must be able to fail: two modules importing each other inside
    functions (the pattern the old cli/track_cli pair had) are reported."""
    pkg = tmp_path / PKG
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n")
    (pkg / "b.py").write_text("def g():\n    from . import a\n")
    assert _find_cycle(_graph(pkg)) == ["eittrack_rs.a", "eittrack_rs.b", "eittrack_rs.a"]
