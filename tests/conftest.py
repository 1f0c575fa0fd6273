"""Shared fixture: ONE small sweep per test session, run through ``jaxcath.cli.main``.

Compiling the solver takes 10-20 s on a small CPU machine, so test_pipeline.py and test_cli.py
share this single run. ``run_sweep`` is wrapped (not replaced) so the tests also get the
in-memory :class:`~jaxcath.study.sweep.SweepResult` the CLI wrote.
"""

from __future__ import annotations

import io
import time
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import jax
import pytest

# Once for the whole suite, before any test runs: float64 available (the gradient and
# reference tests need it; the sweeps still run in the configured float32), and strict dtype
# promotion, so an accidental float32/float64 or int/float mix in the package is an error.
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

SMALL_NAMES = ("vmif-20", "mmvif-40-10", "mvmif-20-10")
SMALL_OVERRIDES = (
    f"design.only={','.join(SMALL_NAMES)}",
    "fit.chunk_size=256",
    "fit.iterations=3",
    "fit.outer_iterations=1",
    "output.progress=false",
    "aorta.spacing_mm=6",
)


@pytest.fixture
def no_compile(monkeypatch):
    """Fail the test if the solver would be compiled (a bad input's error must come before any
    JAX work)."""
    import jaxcath.fit

    def trap(self):
        pytest.fail("a bad input reached the solver's compilation")

    monkeypatch.setattr(jaxcath.fit.LaneSolver, "compile", trap)


@dataclass
class SmallRun:
    root: Path  # output.root (contains only the run folder)
    folder: Path  # root / "small"
    overrides: list  # every override passed to the CLI (output.* included)
    result: object  # the SweepResult the CLI wrote
    rc: int
    stdout: str
    stderr: str
    wall_s: float


@pytest.fixture(scope="session")
def small_run(tmp_path_factory) -> SmallRun:
    import jaxcath.study.sweep as sweep_mod
    from jaxcath import cli

    root = tmp_path_factory.mktemp("small") / "outputs"
    overrides = [*SMALL_OVERRIDES, f"output.root={root}", "output.run_id=small"]
    results = []
    original = sweep_mod.run_sweep

    def recording_run_sweep(cfg, aorta=None, log=None, **kw):
        res = original(cfg, aorta, log, **kw)
        results.append(res)
        return res

    mp = pytest.MonkeyPatch()
    mp.setattr(sweep_mod, "run_sweep", recording_run_sweep)
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    try:
        with redirect_stdout(out), redirect_stderr(err):
            rc = cli.main(["sweep", *overrides])
    finally:
        mp.undo()
    wall = time.perf_counter() - t0
    assert rc == 0, err.getvalue()
    assert len(results) == 1
    return SmallRun(root, root / "small", overrides, results[0], rc, out.getvalue(), err.getvalue(), wall)


def pytest_collection_modifyitems(config, items):
    """Every test that uses :func:`small_run` (directly or through another fixture) is ``slow``:
    the shared sweep compiles the solver (10-20 s), so ``-m "not slow"`` never starts it. The
    other slow tests carry ``@pytest.mark.slow`` (or a module's ``pytestmark``) themselves."""
    for item in items:
        if "small_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)
