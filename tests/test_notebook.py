"""examples/quickstart.ipynb runs from top to bottom (nbclient), shows the table and the 3-D
view inline, and importing jaxcath in it changes no backend."""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a notebook kernel and a fresh interpreter

ROOT = Path(__file__).resolve().parents[1]


def test_quickstart_notebook_runs(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(ROOT / "examples" / "quickstart.ipynb", as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    html = [o["data"].get("text/html", "") for o in outputs if o.output_type in ("execute_result", "display_data")]
    assert any("id='ranking'" in h for h in html)  # the table
    kinds = {k for o in outputs if o.output_type in ("execute_result", "display_data") for k in o["data"]}
    assert "application/vnd.plotly.v1+json" in kinds or any("plotly" in h for h in html)  # the 3-D view


def test_import_changes_no_backend(tmp_path):
    """In a fresh interpreter: importing jaxcath (and its output room) leaves matplotlib's backend,
    XLA_FLAGS and JAX's x64 switch alone."""
    import subprocess
    import sys

    code = (
        "import os, matplotlib; b = matplotlib.get_backend(); import jaxcath, jaxcath.output; import jax; "
        "assert matplotlib.get_backend() == b, matplotlib.get_backend(); "
        "assert 'XLA_FLAGS' not in os.environ; assert not jax.config.jax_enable_x64; print('ok')"
    )
    import os

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # an earlier test's CLI call set it here
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr
