"""Command line: ``jaxcath sweep``, ``cohort``, ``sensitivity``, ``optimize``, ``centerline``,
``export`` and ``rod``, each dispatched to its module in :mod:`jaxcath.commands`.

Exit status:

* 0: done; the run folder is complete and every configuration's fits were sound.
* 2: a user error (a typo in a key, a value out of range, a bad file, a run id in use, a study
  too large for the memory limit, a full disk or a lost permission while writing): one
  ``jaxcath: error: ...`` line, no traceback, no run folder (a staging folder with finished
  blocks is kept for the same command to resume, and the line says so).
* 3: the run folder is complete, but some configurations have non-finite or infeasible fits;
  they are not ranked (``scores.csv``'s ``note`` column says which), so check them before
  trusting the ranking.
* 130, 143, 129: interrupted by SIGINT, SIGTERM or SIGHUP; no run folder is written (a run
  folder is complete or absent).
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import signal
import sys
import threading
from pathlib import Path

import jaxcath  # the package's one version (jaxcath.__version__); the package never imports the cli

from . import runtime
from .commands import COMMANDS
from .errors import JaxcathError
from .output.staging import write_error


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM or SIGHUP, like KeyboardInterrupt for SIGINT: every
    ``finally`` and ``except BaseException`` on the way out runs (staging folders go)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _signals_raise():
    """SIGTERM and SIGHUP raise :class:`Terminated` while the block runs (main thread only);
    the previous handlers come back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None]

    def handler(signum, frame):
        for s in sigs:  # a second signal while cleaning up must not interrupt the clean-up
            signal.signal(s, signal.SIG_IGN)
        raise Terminated(signum)

    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxcath", description="Patient-specific design of multi-component steerable catheters, batched in JAX."
    )
    p.add_argument("--version", action="version", version=f"jaxcath {jaxcath.__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)  # each sets func= its runner
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = shlex.join(["jaxcath", *argv])  # the manifest's provenance
    if (
        args.command in ("sweep", "cohort", "sensitivity", "optimize")
        and args.config is not None
        and "=" in args.config
    ):
        args.overrides = [args.config] + list(args.overrides)
        args.config = None
    runtime.setup(cache=False)  # XLA flags before JAX starts; sweep and cohort turn the cache on
    try:
        with _signals_raise():
            return args.func(args)
    except JaxcathError as exc:
        print(f"jaxcath: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk or a lost permission outside a run folder's own writers
        err = write_error(exc, Path(exc.filename).parent if exc.filename else Path.cwd())
        if err is None:
            raise
        print(f"jaxcath: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxcath: interrupted (SIGINT); no run folder was written", file=sys.stderr)
        return 130
    except Terminated as exc:
        name = signal.Signals(exc.signum).name
        print(f"jaxcath: terminated ({name}); no run folder was written", file=sys.stderr)
        return 128 + exc.signum


if __name__ == "__main__":
    sys.exit(main())
