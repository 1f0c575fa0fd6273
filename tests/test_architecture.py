"""The package's structure (docs/architecture.md): rooms import one way, no module imports
itself back through others (no import cycles), jaxcath modules are imported at the top of a
module (a short list of exceptions, each with its reason), importing changes no global state,
no module is over 500 lines, benchmarks use only public names."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "jaxcath"

#: Rooms in dependency order: a module may import its own room and rooms of a lower rank.
RANK = {
    "errors": 0,
    "polyline": 0,
    "runtime": 0,
    "config": 1,
    "execute": 1,
    "meshes": 2,
    "catheter": 3,
    "anatomy": 3,
    "fields": 3,
    "fit": 4,
    "mechanics": 4,
    "study": 5,
    "report": 6,
    "output": 7,
    "commands": 8,
    "cli": 9,
    "__init__": 10,
}
TOP_LEVEL = {"__init__.py", "cli.py", "errors.py", "polyline.py", "runtime.py", "py.typed"}
ROOMS = {
    "config",
    "execute",
    "meshes",
    "anatomy",
    "fields",
    "catheter",
    "fit",
    "mechanics",
    "study",
    "report",
    "output",
    "commands",
}

#: The imports of jaxcath modules inside functions, each with why it cannot be at the top
#: (module path relative to jaxcath/, imported module): everything else is imported at the top,
#: so a module's dependencies are read in its first lines and import cycles cannot hide.
FUNCTION_IMPORTS = {
    ("output/rundir.py", "jaxcath.report.run_figures"): "the PNG figures load matplotlib (about 1 s): "
    "only when a folder's figures are drawn, so import jaxcath does not",
}


def _modules():
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _room(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imported_rooms(path: Path) -> set[str]:
    """Rooms a module imports from (relative imports resolved against its package)."""
    tree = ast.parse(path.read_text())
    pkg = list(path.relative_to(PKG).parent.parts)
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)] if node.level > 1 else pkg
                parts = base + (node.module.split(".") if node.module else [])
                if not parts:  # "from . import x" at the top level: x is a room or module
                    out |= {a.name for a in node.names}
                else:
                    out.add(parts[0])
            elif node.module and node.module.split(".")[0] == "jaxcath":
                parts = node.module.split(".")[1:]
                out |= {parts[0]} if parts else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxcath."):
                    out.add(a.name.split(".")[1])
    return out


def test_top_level_holds_only_the_shared_modules_and_the_rooms():
    entries = {p.name for p in PKG.iterdir() if p.name != "__pycache__"}
    assert entries == TOP_LEVEL | ROOMS, entries ^ (TOP_LEVEL | ROOMS)
    for room in ROOMS:
        assert (PKG / room / "__init__.py").is_file(), room


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PKG)))
def test_rooms_import_one_way(path):
    room = _room(path)
    for other in _imported_rooms(path) - {room}:
        assert other in RANK, f"{path}: imports unknown room {other!r}"
        assert RANK[other] < RANK[room], f"{path.relative_to(PKG)} ({room}) imports {other}: against the direction"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _is_module(name: str) -> bool:
    base = ROOT.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _jaxcath_imports(path: Path):
    """Every import of a jaxcath module in ``path`` (top level and inside functions), as
    ``(node, module name, inside a function)``: ``from a import b`` names ``a.b`` when ``b`` is a
    module, else ``a``."""
    tree = ast.parse(path.read_text())
    here = _module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    in_function = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function |= {id(n) for n in ast.walk(fn)}
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] + (node.module.split(".") if node.module else [])
            else:
                base = (node.module or "").split(".")
            if base[0] != "jaxcath":
                continue
            base = ".".join(base)
            names = [f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.split(".")[0] == "jaxcath"]
        for name in dict.fromkeys(names):
            yield node, name, id(node) in in_function


def test_no_import_cycles_between_modules():
    """The graph of every jaxcath-to-jaxcath import (function-level ones too) has no cycle."""
    graph = {_module_name(p): set() for p in _modules()}
    for p in _modules():
        graph[_module_name(p)] |= {name for _, name, _ in _jaxcath_imports(p)} - {_module_name(p)}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(n) :] + [n]))
            if n not in state:
                visit(n)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_jaxcath_modules_are_imported_at_the_top():
    """No function imports a jaxcath module, except :data:`FUNCTION_IMPORTS` (each with its reason,
    at the place in a comment)."""
    found = set()
    for p in _modules():
        rel = str(p.relative_to(PKG))
        for node, name, inside in _jaxcath_imports(p):
            if inside:
                found.add((rel, name))
                assert (rel, name) in FUNCTION_IMPORTS, f"{rel}:{node.lineno} imports {name} inside a function"
    assert found == set(FUNCTION_IMPORTS), set(FUNCTION_IMPORTS) - found  # a stale exception goes too


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PKG)))
def test_no_module_over_500_lines(path):
    assert len(path.read_text().splitlines()) <= 500


@pytest.mark.slow
def test_importing_every_module_changes_no_global_state():
    """MPLBACKEND=svg stays svg, x64 stays off, XLA_FLAGS and the compile cache stay unset."""
    code = """
import importlib, os, pkgutil
import jaxcath
names = [m.name for m in pkgutil.walk_packages(jaxcath.__path__, "jaxcath.")]
for n in names:
    importlib.import_module(n)
import jax, matplotlib
print(len(names), matplotlib.get_backend(), jax.config.jax_enable_x64, os.environ.get("XLA_FLAGS", "-"),
      jax.config.jax_compilation_cache_dir)
"""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    env["MPLBACKEND"] = "svg"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    n, backend, x64, flags, cache = p.stdout.split()
    assert int(n) >= 40 and backend == "svg" and x64 == "False" and flags == "-" and cache == "None", p.stdout


def test_benchmarks_and_examples_use_public_names_only():
    for path in sorted((ROOT / "benchmarks").glob("*.py")) + sorted((ROOT / "examples").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxcath"):
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports private {private} from {node.module}"
                assert not any(part.startswith("_") for part in node.module.split(".")), (path.name, node.module)
