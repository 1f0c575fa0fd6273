"""Packaging that tells the truth: one version everywhere, every subpackage in the wheel's
package list, and provenance in manifest.json (input files' SHA-256, the command line, the git
commit)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_one_version():
    import jaxcath

    p = subprocess.run([sys.executable, "-m", "jaxcath.cli", "--version"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0 and p.stdout.strip() == f"jaxcath {jaxcath.__version__}"
    assert metadata.version("jaxcath") == jaxcath.__version__
    py = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert py["project"]["dynamic"] == ["version"] and "version" not in py["project"]
    assert jaxcath.__version__ in (ROOT / "CHANGELOG.md").read_text()
    assert (ROOT / "LICENSE").is_file()


def test_every_room_is_packaged():
    """The wheel's package list finds every subpackage (a plain ``packages = ["jaxcath"]``
    shipped the top level alone)."""
    from setuptools import find_packages

    py = tomllib.loads((ROOT / "pyproject.toml").read_text())
    include = py["tool"]["setuptools"]["packages"]["find"]["include"]
    found = set(find_packages(str(ROOT), include=include))
    rooms = {f"jaxcath.{p.parent.name}" for p in (ROOT / "jaxcath").glob("*/__init__.py")}
    assert rooms and rooms | {"jaxcath"} <= found


def test_manifest_records_provenance(small_run):
    m = json.loads((small_run.folder / "manifest.json").read_text())
    prov = m["provenance"]
    assert prov["inputs"] == {}  # the built-in aorta has no input file
    assert prov["command"].startswith("jaxcath sweep ") and "output.run_id=small" in prov["command"]
    if (ROOT / ".git").exists():
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert prov["git"]["commit"] == head.strip() and isinstance(prov["git"]["dirty"], bool)


def test_input_files_are_hashed(tmp_path):
    from jaxcath.output.rundir import provenance

    mesh = tmp_path / "a.stl"
    mesh.write_bytes(b"solid a\nendsolid a\n")
    prov = provenance(str(mesh))
    assert prov["inputs"] == {str(mesh.resolve()): hashlib.sha256(mesh.read_bytes()).hexdigest()}
    shared = ROOT.parent / "shared" / "data" / "synthaorta"
    if shared.is_dir():
        ins = provenance(f"synthaorta:{shared}#1")["inputs"]
        assert any(k.endswith("MeshNodes_1.bin") for k in ins) and len(ins) >= 4
