"""``jaxcath optimize``: actuator lengths optimised continuously per topology (optax), re-evaluated
beside the best grid designs exactly as ``jaxcath sweep`` of the user's configuration would
evaluate them (the optimisation alone fits with the gradient-friendly point-to-segment fit), and
its run folder: ``optimized.csv``, ``optimized.png``, the grid sweep's ``scores.csv`` (the first
patient's), ``config.toml`` (the user's configuration, which the grid sweep and the
re-evaluation ran) and ``manifest.json`` (see ``outputs/README.md``). Complete or absent, like
every run folder."""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import shlex
from pathlib import Path

import numpy as np

from .. import runtime
from ..anatomy.load import load_anatomy
from ..config import to_toml
from ..output.rundir import file_hashes, fmt_number, platform_info, provenance, write_csv, write_scores
from ..output.staging import RunFolder, claim_run_folder
from ..report.command_figures import plot_optimized
from ..report.notes import versions
from ..study.cohort import expand_patients, patient_names
from ..study.optimize import run_optimize
from .common import check_patients, config_arguments, gradient_config, load

__all__ = ["OPTIMIZED_COLUMNS", "write_optimized", "add_parser", "run"]

OPTIMIZED_COLUMNS = [
    "topology",
    "name",
    "lengths_mm",
    "d_p",
    "theta_rad",
    "objective",
    "grid_name",
    "grid_d_p",
    "grid_theta_rad",
    "grid_objective",
    "note",
]


def write_optimized(
    rows: list[dict],
    grid_result,
    trace,
    grid_objective: dict,
    final_objective: dict,
    folder: RunFolder,
    manifest_extra: dict,
    re_evaluation: str = "",
) -> Path:
    """Fill the claimed ``folder`` and commit it; ``rows`` are :data:`OPTIMIZED_COLUMNS` dicts;
    ``re_evaluation`` (how the answers were evaluated) heads ``config.toml`` as a comment."""

    def fill(tmp: Path, run_id: str) -> None:
        cell = lambda v: fmt_number(v) if isinstance(v, (float, np.floating)) else v
        write_csv(tmp / "optimized.csv", OPTIMIZED_COLUMNS, [{k: cell(v) for k, v in r.items()} for r in rows])
        write_scores(grid_result, tmp / "scores.csv")
        head = f"# {re_evaluation}\n" if re_evaluation else ""
        (tmp / "config.toml").write_text(head + to_toml(grid_result.cfg))
        np.savez_compressed(
            tmp / "trace.npz",
            topology=trace.topology.astype(str),
            start_name=trace.start_name,
            lengths_mm=trace.lengths,
            objective=trace.objective,
            best_lengths_mm=trace.best,
        )
        if grid_result.cfg.output.figures:
            plot_optimized(trace, grid_objective, final_objective, tmp / "optimized.png")
        manifest = {
            "run_id": run_id,
            "kind": "optimize",
            "created": _dt.datetime.now().isoformat(timespec="seconds"),
            **manifest_extra,
            "versions": versions(),
            "platform": platform_info(grid_result.cfg.fit),
            "files": file_hashes(tmp),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, default=float) + "\n")

    return folder.fill(fill)


def add_parser(sub) -> None:
    op = sub.add_parser(
        "optimize",
        help="optimise actuator lengths continuously per topology (optax), "
        "re-evaluated exactly beside the best grid designs",
    )
    config_arguments(op, "optimize.steps=20")
    op.add_argument(
        "--patients",
        nargs="+",
        metavar="SPEC",
        help="optimise over these patients (as cohort's), their worst case or mean (optimize.aggregate)",
    )
    op.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    notes: list[str] = []
    cfg = load(args)  # the grid sweep and the re-evaluation: exactly `jaxcath sweep` of it
    gradient_fit = gradient_config(cfg, notes, converge=False).fit  # the optimisation's fits
    check_patients(args.patients or [])
    for line in notes:
        print(f"optimize: {line}")
    runtime.enable_cache()
    with claim_run_folder(cfg.output.root, cfg.output.run_id, prefix="optimize-") as folder:
        if args.patients:
            specs = expand_patients(args.patients)
            aortas = [
                dataclasses.replace(load_anatomy(cfg.aorta, mesh=s), name=n)
                for s, n in zip(specs, patient_names(specs))
            ]
        else:
            aortas = [load_anatomy(cfg.aorta)]
        for a in aortas:
            for line in a.notes:
                print(f"aorta {a.name}: {line}")
        result = run_optimize(cfg, aortas, log=print, gradient_fit=gradient_fit)
        o = cfg.optimize
        prov = provenance(aortas[0].source, cfg.aorta, args.command_line)
        for a in aortas[1:]:  # every patient's input files
            prov["inputs"].update(provenance(a.source)["inputs"])
        extra = {
            "command": shlex.split(args.command_line),
            "provenance": prov,
            "patients": [a.name for a in aortas],
            "d_ref_mm": [r[0] for r in result.refs],
            "theta_ref_rad": [r[1] for r in result.refs],
            "alpha": cfg.score.alpha,
            "beta": cfg.score.beta,
            "aggregate": o.aggregate,
            "steps": o.steps,
            "learning_rate_mm": o.learning_rate,
            "starts": o.starts,
            "sharpness_per_mm": o.sharpness,
            "smooth_max_rad": o.smooth_max,
            "surrogate_mesh_resolution_mm": o.mesh_resolution_mm,
            "penetration_distance": cfg.penetration.distance,
            "re_evaluation": result.re_evaluation,
            "optimisation_fit": {
                "distance": gradient_fit.distance,
                "polish_iterations": gradient_fit.polish_iterations,
            },
            "notes": notes,
            "timings_s": {k: round(float(v), 3) for k, v in result.timings_s.items()},
        }
        path = write_optimized(
            result.rows,
            result.grid[0],
            result.trace,
            result.grid_objective,
            result.final_objective,
            folder,
            extra,
            result.re_evaluation,
        )
    print(f"run folder: {path}")
    print(result.re_evaluation)
    print(f"{'topology':<8} {'optimised':<18} {'objective':>9}   {'grid':<14} {'objective':>9}")
    for r in result.rows:
        print(
            f"{r['topology']:<8} {r['name']:<18} {r['objective']:9.4f}   {r['grid_name']:<14} "
            f"{r['grid_objective']:9.4f}  {r['note']}"
        )
    print(
        f"total {result.timings_s['total']:.1f} s (grid sweep {result.timings_s['grid_sweep']:.1f} s, optimisation "
        f"{result.timings_s['optimize']:.1f} s of which fits {result.timings_s['optimize_fit']:.1f} s, "
        f"re-evaluation {result.timings_s['re_evaluate']:.1f} s)"
    )
    return 0
