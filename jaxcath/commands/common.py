"""What the commands share: the configuration as a command loads it, the exit status of an
untrusted ranking, the note an interrupted run leaves, and the checks of ``--patients``."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
from pathlib import Path

import jax

from ..config import load_config
from ..errors import JaxcathError, WriteError
from ..output.staging import write_error
from ..report.notes import trust_note

__all__ = ["EXIT_UNTRUSTED", "load", "trust", "keep_note", "check_patients", "gradient_config", "config_arguments"]

#: Exit status of a complete run whose ranking leaves out configurations with failed fits.
EXIT_UNTRUSTED = 3


def config_arguments(p: argparse.ArgumentParser, example: str = "") -> None:
    """The positional ``config`` (a TOML file) and ``overrides`` (dotted key=value) of a command."""
    p.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides" + (f", e.g. {example}" if example else ""))


def load(args: argparse.Namespace):
    """The configuration of ``args.config`` and ``args.overrides``, checked; a score note is
    printed, and ``fit.dtype=float64`` turns on JAX's 64-bit mode (the application may set
    JAX's global state; the library never does)."""
    if args.config is not None and not Path(args.config).exists() and not args.config.endswith(".toml"):
        raise JaxcathError(f"'{args.config}' is neither a config file nor a key=value override")
    cfg = load_config(args.config, args.overrides)
    if cfg.score.note:  # eq. (11) kept as written; recorded in manifest.json and report.html too
        print(f"note: {cfg.score.note}")
    if cfg.fit.needs_x64:
        jax.config.update("jax_enable_x64", True)
    return cfg


def trust(results) -> int:
    """Print one warning line and return :data:`EXIT_UNTRUSTED` when any ranking left out
    configurations with failed fits; 0 otherwise."""
    notes = [(r.aorta.name, trust_note(r)) for r in results]
    notes = [(n, t) for n, t in notes if t]
    if not notes:
        return 0
    where = (
        notes[0][1]
        if len(results) == 1
        else f"{notes[0][0]}: {notes[0][1]}" + (f" (and {len(notes) - 1} more patients)" if len(notes) > 1 else "")
    )
    print(f"jaxcath: warning: {where}; exit status {EXIT_UNTRUSTED}", file=sys.stderr)
    return EXIT_UNTRUSTED


@contextlib.contextmanager
def keep_note(folder):
    """On the way out of an interrupted or failed run: one line saying where its finished
    blocks are kept and how to resume them; a full disk (or a lost permission) is one error line
    that says so itself (:func:`~jaxcath.output.staging.write_error`)."""
    note = True
    try:
        yield
    except WriteError:
        note = False
        raise
    except OSError as exc:
        err = write_error(exc, folder.staging)
        if err is None:
            raise
        note = False
        raise err from None
    finally:
        if folder.kept and note:
            print(
                f"jaxcath: the finished blocks are kept in {folder.staging}; the same command with "
                f"output.run_id={folder.run_id} resumes it",
                file=sys.stderr,
            )


def check_patients(patients: list[str]) -> None:
    """``--patients`` takes every word after it: a ``key=value`` there was meant as an override."""
    bad = [p for p in patients if "=" in p and not Path(p).exists()]
    if bad:
        raise JaxcathError(
            f"'{bad[0]}' after --patients looks like a key=value override; put overrides before --patients"
        )


def gradient_config(cfg, notes: list[str], converge: bool = True):
    """The config a gradient command fits with: the point-to-segment fit without the point-to-point
    polish (nearest-vertex correspondences make the solution a staircase in the design, whose
    derivative is zero almost everywhere), the configured iteration counts, and JAX's float64.

    The implicit derivative assumes stationary fits. The fit's finish stage
    (:func:`~jaxcath.study.fitting.finish`: without a polish, ``fit.iterations`` more steps in
    one more augmented-Lagrangian round, then twice as many for the problems still at the
    iteration limit, up to ``fit.finish_passes`` times) converges them under the default counts
    (docs/gradients.md: 0 of the default study's 7,793 problems at the limit), so they are no
    longer raised. With ``converge`` (``sensitivity``), ``fit.finish_passes=0`` adds a note that
    the fits may stop at the limit; ``optimize`` (``converge=False``) re-fits at every step and
    checks its answer exactly.
    """
    f = cfg.fit
    if f.distance != "segment" or f.polish_iterations:
        notes.append(
            "fit.distance=segment fit.polish_iterations=0: gradients are of the point-to-segment fit "
            "(the point-to-point polish is piecewise constant in the design)"
        )
        f = dataclasses.replace(f, distance="segment", polish_iterations=0)
    if converge and not f.finish_passes:
        notes.append(
            "fit.finish_passes=0: problems may stop at the iteration limit, where the implicit derivative "
            "(which assumes stationary fits) is not that of the fit"
        )
    jax.config.update("jax_enable_x64", True)
    return dataclasses.replace(cfg, fit=f)
