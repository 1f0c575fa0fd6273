"""Helpers shared by the test modules (imported as ``from helpers import run_cli``, like
``shapes`` and ``conftest``)."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout

from jaxcath import cli


def run_cli(argv):
    """Run ``jaxcath.cli.main(argv)`` in this process with stdout and stderr captured; returns
    ``(rc, stdout, stderr)``."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()
