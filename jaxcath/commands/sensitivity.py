"""The run folder of ``jaxcath sensitivity``: ``sensitivity.csv``, ``sensitivity.png`` (a tornado
chart), the sweep's ``scores.csv``, ``config.toml`` and ``manifest.json`` (see
``outputs/README.md``). Complete or absent, like every run folder."""

from __future__ import annotations

import datetime as _dt
import json
import shlex
import time
from pathlib import Path

import numpy as np

from ..config import to_toml
from .rundir import file_hashes, fmt_number, platform_info, provenance, versions, write_csv, write_scores
from .staging import RunFolder

__all__ = ["SENSITIVITY_COLUMNS", "sensitivity_rows", "write_sensitivity", "plot_tornado"]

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
]


def sensitivity_rows(sens) -> list[dict]:
    """One row per configuration and parameter it has, configurations in the sweep's order."""
    rows = []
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
                }
            )
    return rows


def plot_tornado(sens, order: np.ndarray, path: Path, top: int = 8) -> None:
    """Horizontal bars of each parameter's elasticity of the score, one panel per configuration
    (the ``top`` first of ``order``), largest magnitude at the top."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    picks = [int(i) for i in order[:top]]
    ncol = min(4, max(1, len(picks)))
    nrow = -(-len(picks) // ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.6 * nrow), layout="constrained")
    FigureCanvasAgg(fig)
    for n, c in enumerate(picks):
        ax = fig.add_subplot(nrow, ncol, n + 1)
        e = np.where(sens.present[c], np.nan_to_num(sens.elasticity_score[c]), 0.0)
        idx = [k for k in np.argsort(-np.abs(e)) if sens.present[c, k]][:8][::-1]
        labels = [sens.parameters[k].replace("components.", "").replace("_mm", "") for k in idx]
        ax.barh(range(len(idx)), e[idx], color=["#c0392b" if v > 0 else "#2471a3" for v in e[idx]])
        ax.set_yticks(range(len(idx)), labels, fontsize=7)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_title(f"{sens.names[c]}  (score {sens.score[c]:.3f})", fontsize=9)
        ax.set_xlabel("elasticity of the score, (p/S) dS/dp", fontsize=7)
        ax.tick_params(axis="x", labelsize=7)
    fig.suptitle("Sensitivity of eq. (11)'s score (normalisers fixed); red: increasing p worsens it", fontsize=10)
    fig.savefig(path, dpi=110)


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
            "notes": notes,
            "timings_s": timings,
            "versions": versions(),
            "platform": platform_info(result.cfg),
            "provenance": provenance(result.aorta.source, result.cfg, shlex.join(argv)),
            "files": file_hashes(tmp),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")

    return folder.fill(fill)
