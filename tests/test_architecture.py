"""The package's structure (docs/architecture.md): rooms import one way, importing changes no
global state, no module is over 500 lines, benchmarks use only public names."""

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
    "meshes": 2,
    "catheter": 3,
    "anatomy": 3,
    "fit": 4,
    "study": 5,
    "output": 6,
    "cli": 7,
    "__init__": 8,
}
TOP_LEVEL = {"__init__.py", "cli.py", "errors.py", "polyline.py", "runtime.py", "py.typed"}
ROOMS = {"config", "meshes", "anatomy", "catheter", "fit", "study", "output"}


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
