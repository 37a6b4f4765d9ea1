"""The package's import structure: no import circles, and data flowing one way.

1. Every module of the package imports alone, first, in a fresh interpreter (one subprocess per
   module): a circle only shows when one of its modules is the first one imported.
2. The static graph of *module-level* imports has no cycle. Module level means the statements
   that run when the module is imported: the module body, including ``if``/``try``/``with``
   blocks and class bodies, but not function bodies (imports deferred until a call) and not
   ``if TYPE_CHECKING:`` blocks (never run). ``import a.b.c`` and ``from a.b import c`` count
   as imports of every package on the way (``a``, ``a.b``) and of the module itself (``a.b.c``
   when it is one). A module's own parent packages are not counted as its imports (Python runs
   them first, but a package that imports its submodules, as ``drumrheo`` imports
   ``drumrheo.errors``, is not a circle).
3. The layers: the analysis (`drumrheo.data`, `.fields`, `.rheology`, `.report`,
   `drumrheo.analysis`) never imports `drumrheo.sim`, `drumrheo.config` or `drumrheo.cli`, and
   only `drumrheo.fields.native` (its field kernel) and `drumrheo.data.checkpoint` (the
   checkpoint is the engine's file, read by the engine) touch `drumrheo._core`; `drumrheo.data`
   imports no other layer. Here function-level imports count too.
"""

from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import drumrheo

PACKAGE_DIR = Path(drumrheo.__file__).parent


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE_DIR.rglob("*.py"))}
# `python -m drumrheo` runs the CLI: importing it parses sys.argv and exits.
IMPORTABLE = sorted(m for m in MODULES if m != "drumrheo.__main__")


def test_the_package_is_laid_out_in_layers() -> None:
    for package in ("sim", "data", "fields", "rheology", "report"):
        assert f"drumrheo.{package}" in MODULES, package
    assert "drumrheo.data.paths" in MODULES and "drumrheo.data.schemas" in MODULES
    too_long = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > 400}
    assert not too_long, f"modules over 400 lines: {too_long}"


@pytest.mark.parametrize("module", IMPORTABLE)
def test_module_imports_first_in_a_fresh_interpreter(module: str) -> None:
    proc = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, f"import {module} alone failed:\n{proc.stderr}"


def test_public_api_resolves() -> None:
    """Every name of drumrheo.__all__ (the lazy ones included) and of the subpackages' __all__."""
    proc = subprocess.run([sys.executable, "-c", (
        "import importlib, drumrheo\n"
        "for pkg in ('drumrheo', 'drumrheo.data', 'drumrheo.fields', 'drumrheo.rheology',"
        " 'drumrheo.report'):\n"
        "    m = importlib.import_module(pkg)\n"
        "    for name in m.__all__:\n"
        "        assert getattr(m, name) is not None, (pkg, name)\n"
        "assert set(drumrheo._LAZY) <= set(drumrheo.__all__)\n"
    )], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imported(module: str, node: ast.Import | ast.ImportFrom) -> set[str]:
    """Package modules an import statement runs (every prefix, and from-imported submodules)."""
    names: set[str] = set()
    if isinstance(node, ast.Import):
        targets = [alias.name for alias in node.names]
    else:
        base = node.module or ""
        if node.level:
            is_package = MODULES[module].name == "__init__.py"
            anchor = module.split(".")[: len(module.split(".")) - node.level + is_package]
            base = ".".join([*anchor, *([base] if base else [])])
        targets = [base, *(f"{base}.{alias.name}" for alias in node.names)]
    for target in targets:
        parts = target.split(".")
        for k in range(1, len(parts) + 1):
            prefix = ".".join(parts[:k])
            if prefix in MODULES or prefix == "drumrheo._core":
                names.add(prefix)
    return names


def _module_level_imports(module: str) -> set[str]:
    tree = ast.parse(MODULES[module].read_text())
    found: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for stmt in body:
            if isinstance(stmt, ast.Import | ast.ImportFrom):
                found.update(_imported(module, stmt))
            elif isinstance(stmt, ast.If):
                if not _is_type_checking(stmt.test):
                    visit(stmt.body)
                visit(stmt.orelse)
            elif isinstance(stmt, ast.Try):
                for block in (stmt.body, stmt.orelse, stmt.finalbody,
                              *(h.body for h in stmt.handlers)):
                    visit(block)
            elif isinstance(stmt, ast.With | ast.ClassDef):
                visit(stmt.body)

    visit(tree.body)
    found.discard(module)
    return found


def _all_imports(module: str) -> set[str]:
    """Every import of the module, function-level ones included (TYPE_CHECKING ones too)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.update(_imported(module, node))
    found.discard(module)
    return found


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path [a, b, …, a], or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt):], nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_cycle_finder_finds_a_cycle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_cycle_in_the_module_level_import_graph() -> None:
    graph = {m: _module_level_imports(m) for m in MODULES}
    assert graph["drumrheo.fields.accumulate"] >= {"drumrheo.fields.sums",
                                                   "drumrheo.fields.native"}
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


ANALYSIS = ("drumrheo.data", "drumrheo.fields", "drumrheo.rheology", "drumrheo.report",
            "drumrheo.analysis")


def _in(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_the_analysis_never_needs_the_engine() -> None:
    for module in MODULES:
        if not _in(module, *ANALYSIS):
            continue
        imports = _all_imports(module)
        engine = {m for m in imports if _in(m, "drumrheo.sim", "drumrheo.config", "drumrheo.cli")}
        assert not engine, f"{module} imports {sorted(engine)}"
        # the kernel's entry, the checkpoints' reader, and the kernel's reading of codecs
        # (pyarrow's aborts on an unknown one)
        if module not in ("drumrheo.fields.native", "drumrheo.data.checkpoint",
                          "drumrheo.data.recode"):
            assert "drumrheo._core" not in imports, f"{module} imports drumrheo._core"
        if _in(module, "drumrheo.data"):
            other = {m for m in imports if m.startswith("drumrheo.")
                     # _lazy: the packages' lazy re-export helper, which imports nothing of ours
                     and not _in(m, "drumrheo.data", "drumrheo.errors", "drumrheo._lazy",
                                 "drumrheo._core")}
            assert not other, f"{module} imports {sorted(other)}"


def test_data_flows_downstream_only() -> None:
    """fields never import rheology or report; rheology never imports report."""
    for module in MODULES:
        imports = _all_imports(module)
        if _in(module, "drumrheo.fields"):
            assert not {m for m in imports if _in(m, "drumrheo.rheology", "drumrheo.report",
                                                  "drumrheo.analysis")}, module
        if _in(module, "drumrheo.rheology"):
            assert not {m for m in imports if _in(m, "drumrheo.report", "drumrheo.analysis")}, \
                module


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is a dev dependency")
def test_core_stub_matches_the_native_module() -> None:
    """python/drumrheo/_core.pyi against the compiled module, by mypy's stubtest."""
    allowlist = Path(__file__).parent / "stubtest-allowlist.txt"
    cmd = [sys.executable, "-m", "mypy.stubtest", "drumrheo._core"]
    if allowlist.exists():
        cmd += ["--allowlist", str(allowlist)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
