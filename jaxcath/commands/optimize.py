"""The run folder of ``jaxcath optimize``: ``optimized.csv``, ``optimized.png``, the grid sweep's
``scores.csv`` (the first patient's), ``config.toml`` and ``manifest.json`` (see
``outputs/README.md``). Complete or absent, like every run folder."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

import numpy as np

from ..config import to_toml
from .rundir import file_hashes, fmt_number, platform_info, versions, write_csv, write_scores
from .staging import RunFolder

__all__ = ["OPTIMIZED_COLUMNS", "write_optimized", "plot_optimized"]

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


def plot_optimized(trace, grid_objective: dict, final_objective: dict, path: Path) -> None:
    """Surrogate objective against iteration, one panel per topology (a line per start), with
    the exact objective of the topology's best grid design (dashed) and of the optimised
    design after re-evaluation (star)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    tops = list(dict.fromkeys(trace.topology.tolist()))
    fig = Figure(figsize=(4.0 * len(tops), 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    steps = np.arange(trace.objective.shape[0])
    for n, top in enumerate(tops):
        ax = fig.add_subplot(1, len(tops), n + 1)
        for s in np.nonzero(trace.topology == top)[0]:
            ax.plot(steps, trace.objective[:, s], lw=1.2, label=f"from {trace.start_name[s]}")
        if top in grid_objective and np.isfinite(grid_objective[top]):
            ax.axhline(grid_objective[top], color="k", ls="--", lw=1, label="best grid design (exact)")
        if top in final_objective and np.isfinite(final_objective[top]):
            ax.plot([steps[-1]], [final_objective[top]], "*", ms=12, color="#c0392b", label="optimised (exact)")
        ax.set_title(top, fontsize=10)
        ax.set_xlabel("iteration", fontsize=8)
        ax.set_ylabel("objective (surrogate; exact marked)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    fig.suptitle("Continuous actuator lengths: alpha d_p/d_ref + beta theta/theta_ref, normalisers fixed", fontsize=10)
    fig.savefig(path, dpi=110)


def write_optimized(
    rows: list[dict],
    grid_result,
    trace,
    grid_objective: dict,
    final_objective: dict,
    folder: RunFolder,
    manifest_extra: dict,
) -> Path:
    """Fill the claimed ``folder`` and commit it; ``rows`` are :data:`OPTIMIZED_COLUMNS` dicts."""

    def fill(tmp: Path, run_id: str) -> None:
        cell = lambda v: fmt_number(v) if isinstance(v, (float, np.floating)) else v
        write_csv(tmp / "optimized.csv", OPTIMIZED_COLUMNS, [{k: cell(v) for k, v in r.items()} for r in rows])
        write_scores(grid_result, tmp / "scores.csv")
        (tmp / "config.toml").write_text(to_toml(grid_result.cfg))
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
            "platform": platform_info(grid_result.cfg),
            "files": file_hashes(tmp),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, default=float) + "\n")

    return folder.fill(fill)
