"""``jaxcath sensitivity``: gradients of d_p, theta and the score with respect to the design and
the anatomy, by implicit differentiation through the fit, and its run folder:
``sensitivity.csv``, ``sensitivity.png`` (a tornado chart), the sweep's ``scores.csv``,
``config.toml`` and ``manifest.json`` (see ``outputs/README.md``). Complete or absent, like
every run folder."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import shlex
import time
from pathlib import Path

import numpy as np

from .. import runtime
from ..config import to_toml
from ..output.rundir import file_hashes, fmt_number, platform_info, provenance, write_csv, write_scores
from ..output.staging import RunFolder, claim_run_folder
from ..report.command_figures import plot_tornado
from ..report.notes import versions
from ..study import sweep  # load_aorta, run_sweep through the module: tests replace them
from ..study.sensitivity import sensitivities
from .common import config_arguments, gradient_config, load, trust

__all__ = ["SENSITIVITY_COLUMNS", "sensitivity_rows", "write_sensitivity", "add_parser", "run"]

SENSITIVITY_COLUMNS = [
    "name",
    "parameter",
    "value",
    "unit",
    "d_p",
    "theta_rad",
    "grad_d_p",
    "grad_theta",
    "grad_score",
    "elasticity_score",
    "theta_tie",
    "grad_theta_first",
]


def sensitivity_rows(sens) -> list[dict]:
    """One row per configuration and parameter it has, configurations in the sweep's order.

    ``theta_tie`` is 1 where theta's maximum is tied between terms with different derivatives
    (``grad_theta`` there is the midpoint of theta's one-sided derivatives, see
    :mod:`jaxcath.study.sensitivity`), else 0; ``grad_theta_first`` is the first maximiser's
    derivative (``grad_theta`` where there is no tie)."""
    rows = []
    C = len(sens.names)
    tie = np.zeros(C, bool) if sens.theta_tie is None else np.asarray(sens.theta_tie, bool)
    first = sens.grad_theta if sens.grad_theta_first is None else sens.grad_theta_first
    for c, name in enumerate(sens.names):
        for k, par in enumerate(sens.parameters):
            if not sens.present[c, k]:
                continue
            f = fmt_number
            rows.append(
                {
                    "name": str(name),
                    "parameter": par,
                    "value": f(sens.value[c, k]),
                    "unit": sens.units[k],
                    "d_p": f(sens.d_p[c]),
                    "theta_rad": f(sens.theta[c]),
                    "grad_d_p": f(sens.grad_d_p[c, k]),
                    "grad_theta": f(sens.grad_theta[c, k]),
                    "grad_score": f(sens.grad_score[c, k]),
                    "elasticity_score": f(sens.elasticity_score[c, k]),
                    "theta_tie": str(int(tie[c])),
                    "grad_theta_first": f(first[c, k]),
                }
            )
    return rows


def write_sensitivity(result, sens, folder: RunFolder, argv: list[str], notes: list[str]) -> Path:
    """Fill the claimed ``folder`` with the sensitivity run's files and commit it."""

    def fill(tmp: Path, run_id: str) -> None:
        t0 = time.perf_counter()
        write_csv(tmp / "sensitivity.csv", SENSITIVITY_COLUMNS, sensitivity_rows(sens))
        write_scores(result, tmp / "scores.csv")
        (tmp / "config.toml").write_text(to_toml(result.cfg))
        order = np.argsort(np.where(np.isfinite(sens.score), sens.score, np.inf), kind="stable")
        if result.cfg.output.figures:
            plot_tornado(sens, order, tmp / "sensitivity.png", result.cfg.sensitivity.top)
        timings = {k: round(float(v), 4) for k, v in result.timings_s.items()}
        timings["gradients"] = round(sens.seconds, 4)
        timings["write"] = round(time.perf_counter() - t0, 4)
        manifest = {
            "run_id": run_id,
            "kind": "sensitivity",
            "created": _dt.datetime.now().isoformat(timespec="seconds"),
            "command": argv,
            "aorta": result.aorta.name,
            "aorta_notes": list(result.aorta.notes),
            "configurations": int(result.batch.n_configs),
            "problems": int(result.n_problems),
            "parameters": list(sens.parameters),
            "d_ref_mm": sens.d_ref,
            "theta_ref_rad": sens.theta_ref,
            "alpha": result.cfg.score.alpha,
            "beta": result.cfg.score.beta,
            "penetration_distance": result.cfg.penetration.distance,
            "theta_ties": int(sens.theta_ties),
            "theta_tie_rtol": float(sens.theta_tie_rtol),
            "theta_tie_gradient": "midpoint of the tied terms' derivatives (the mean of the one-sided derivatives)",
            "notes": notes,
            "timings_s": timings,
            "versions": versions(),
            "platform": platform_info(result.cfg.fit),
            "provenance": provenance(result.aorta.source, result.cfg.aorta, shlex.join(argv)),
            "files": file_hashes(tmp),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")

    return folder.fill(fill)


def add_parser(sub) -> None:
    se = sub.add_parser(
        "sensitivity",
        help="gradients of d_p, theta and the score with respect to the design "
        "and the anatomy, by implicit differentiation through the fit",
    )
    config_arguments(se, "design.only=mvmif-20-10")
    se.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    notes: list[str] = []
    cfg = gradient_config(load(args), notes)
    for line in notes:
        print(f"sensitivity: {line}")
    runtime.enable_cache()
    with claim_run_folder(cfg.output.root, cfg.output.run_id, prefix="sensitivity-") as folder:
        aorta = sweep.load_aorta(cfg)
        for line in aorta.notes:
            print(f"aorta: {line}")
        result = sweep.run_sweep(cfg, aorta, log=print)
        # the implicit derivative assumes stationary fits: say how many are not
        print(f"problem status: {result.status_causes().describe(result.status)}")
        sens = sensitivities(result)
        path = write_sensitivity(result, sens, folder, shlex.split(args.command_line), notes)
    print(f"run folder: {path}")
    print(
        f"gradients of {len(sens.names)} configurations x {len(sens.parameters)} parameters in "
        f"{sens.seconds:.1f} s (fit {result.timings_s['fit']:.1f} s); d_ref {sens.d_ref:.3f} mm, "
        f"theta_ref {sens.theta_ref:.3f} rad"
    )
    if sens.theta_ties:
        print(
            f"theta ties (terms within {sens.theta_tie_rtol:.2g} of theta, relative, with different derivatives) in "
            f"{sens.theta_ties} configurations: grad_theta there is the midpoint of the tied terms' derivatives "
            "(theta_tie=1 in sensitivity.csv; grad_theta_first the first maximiser's)"
        )
    order = np.argsort(np.where(np.isfinite(sens.score), sens.score, np.inf), kind="stable")
    print(f"{'name':<16} {'score':>7}  largest elasticities of the score")
    for c in order[:10]:
        e = np.where(sens.present[c], np.nan_to_num(sens.elasticity_score[c]), 0.0)
        top = np.argsort(-np.abs(e))[:3]
        print(
            f"{sens.names[c]:<16} {sens.score[c]:7.4f}  "
            + ", ".join(f"{sens.parameters[k].replace('components.', '')} {e[k]:+.2f}" for k in top)
        )
    return trust([result])
