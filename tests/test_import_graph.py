"""The package's import graph is honest: imports at module top (only ``deps.py`` imports inside
functions: the optional and heavy native dependencies), no dynamic imports, no import cycles, and the
layer order of docs/DESIGN.md, enforced by the import-linter contracts in pyproject.toml.

import-linter (and grimp, which it installs) is in the dev extra, which `make test` installs.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path
from typing import List

import networkx as nx
import pytest

import scan2cad_jrd

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "scan2cad_jrd"
#: the one module allowed to import inside functions (optional / heavy dependencies, with install hints)
DEPS = PACKAGE / "deps.py"

grimp = pytest.importorskip("grimp", reason="grimp comes with import-linter (pip install -e '.[dev]')")


def function_imports(source: str, filename: str = "<string>") -> List[str]:
    """``file:line: statement`` of every import statement inside a function or method (at any depth)."""
    found: List[str] = []

    class Visitor(ast.NodeVisitor):
        depth = 0

        def visit_FunctionDef(self, node: ast.AST) -> None:
            self.depth += 1
            self.generic_visit(node)
            self.depth -= 1

        visit_AsyncFunctionDef = visit_FunctionDef

        def visit_Import(self, node: ast.AST) -> None:
            if self.depth:
                found.append(f"{filename}:{node.lineno}: {ast.unparse(node)}")

        visit_ImportFrom = visit_Import

    Visitor().visit(ast.parse(source, filename))
    return found


def dynamic_imports(source: str, filename: str = "<string>") -> List[str]:
    """``file:line: call`` of every ``importlib.import_module(...)`` / ``__import__(...)`` call."""
    out = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else "")
            if name in ("import_module", "__import__"):
                out.append(f"{filename}:{node.lineno}: {ast.unparse(node)}")
    return out


def _package_files() -> List[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p != DEPS)


def test_the_checked_package_is_this_checkout():
    assert Path(scan2cad_jrd.__file__).resolve().parent == PACKAGE


def test_no_imports_inside_functions_outside_deps():
    found = [hit for p in _package_files() for hit in function_imports(p.read_text("utf-8"), str(p.relative_to(ROOT)))]
    assert found == [], "imports inside functions (move them to the module top, or behind deps.py):\n" + "\n".join(found)


def test_no_dynamic_imports():
    found = [hit for p in _package_files() for hit in dynamic_imports(p.read_text("utf-8"), str(p.relative_to(ROOT)))]
    assert found == [], "dynamic imports hide edges of the import graph:\n" + "\n".join(found)


def test_deps_is_the_one_place_importing_inside_functions():
    """The counters can fail: they see deps.py's imports, a method's, a nested function's and a dynamic one."""
    assert len(function_imports(DEPS.read_text("utf-8"))) >= 4
    src = ("import os\n"
           "def f():\n    import json\n    def g():\n        from a import b\n"
           "class C:\n    import re\n    def m(self):\n        import sys\n"
           "x = __import__('os')\n")
    assert [h.split(": ", 1)[1] for h in function_imports(src)] == ["import json", "from a import b", "import sys"]
    assert len(dynamic_imports(src + "import importlib\ny = importlib.import_module('json')\n")) == 2


def _module_graph() -> nx.DiGraph:
    g = grimp.build_graph("scan2cad_jrd", cache_dir=None)  # TYPE_CHECKING imports count too
    graph = nx.DiGraph()
    graph.add_nodes_from(g.modules)
    for m in g.modules:
        graph.add_edges_from((m, d) for d in g.find_modules_directly_imported_by(m))
    return graph


def test_no_import_cycles_between_modules():
    graph = _module_graph()
    assert graph.number_of_nodes() > 150 and graph.has_edge("scan2cad_jrd.pipeline.registry",
                                                           "scan2cad_jrd.pipeline.stages.model")
    cycles = [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1]
    loops = [nx.find_cycle(graph.subgraph(c)) for c in cycles]
    chains = [" -> ".join([u for u, _ in loop] + [loop[0][0]]) for loop in loops]
    assert cycles == [], "import cycles:\n" + "\n".join(chains)


def _lint_imports(*args: str) -> subprocess.CompletedProcess:
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(no_cache=True, no_logo=True, {', '.join(args)}))")
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_import_linter_contracts_are_kept():
    """The layers, the generator rule, no CLI parsing in the library, acyclic siblings (pyproject.toml)."""
    pytest.importorskip("importlinter", reason="import-linter is in the dev extra")
    res = _lint_imports()
    assert res.returncode == 0, res.stdout[-6000:] + res.stderr[-2000:]
    assert "4 kept, 0 broken" in res.stdout, res.stdout[-3000:]


def test_import_linter_sees_the_package(tmp_path):
    """The check above can fail: a contract the code breaks (errors above cli) is reported broken."""
    pytest.importorskip("importlinter", reason="import-linter is in the dev extra")
    cfg = tmp_path / "inverted.ini"
    cfg.write_text("[importlinter]\nroot_package = scan2cad_jrd\n\n[importlinter:contract:inverted]\n"
                   "name = inverted\ntype = layers\nlayers =\n    scan2cad_jrd.errors\n    scan2cad_jrd.cli\n")
    res = _lint_imports(f"config_filename={str(cfg)!r}")
    assert res.returncode == 1 and "scan2cad_jrd.cli is not allowed to import scan2cad_jrd.errors" in res.stdout, \
        res.stdout[-3000:] + res.stderr[-2000:]
