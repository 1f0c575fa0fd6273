"""The figures of the cohort, sensitivity and optimize folders: the cohort's scores per patient,
the sensitivity run's tornado chart of elasticities, and the optimisation's objective against
iteration. Drawn on :class:`matplotlib.figure.Figure` (no pyplot: no backend switch); matplotlib
(about 1 s to import) is imported in each function, so ``import jaxcath`` does not load it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..study.cohort import CohortTable

__all__ = ["MARKED_PATIENTS", "plot_cohort", "plot_tornado", "plot_optimized"]

#: Up to this many patients, the cohort figure marks each; beyond, a box per configuration.
MARKED_PATIENTS = 10


def plot_cohort(t: CohortTable, path: Path, top: int = 20) -> None:
    """Figure: the ``top`` configurations by worst case; per patient score (a marker each, or
    beyond :data:`MARKED_PATIENTS` patients their distribution as a box), mean and worst."""
    from matplotlib.figure import Figure  # heavy: see the module's docstring

    idx = [i for i in t.order if t.complete[i]][:top]
    P = len(t.patients)
    fig = Figure(figsize=(8.5, 0.32 * len(idx) + 1.6))
    ax = fig.subplots()
    y = np.arange(len(idx))[::-1]
    ax.barh(y, t.worst[idx], color="0.85", label="worst case")
    markers = "osD^v<>ph*"
    used = [p for p in range(P) if not t.left_out[p]]
    if len(used) <= MARKED_PATIENTS:
        for p in used:
            ax.scatter(t.score[idx, p], y, s=18, marker=markers[p % len(markers)], zorder=3, label=t.patients[p])
    elif idx:  # many patients: one marker each would be noise; their distribution per configuration
        ax.boxplot(
            [t.score[i, used] for i in idx],
            positions=y,
            vert=False,
            widths=0.5,
            showfliers=True,
            flierprops={"markersize": 2},
            medianprops={"color": "tab:blue"},
            zorder=3,
        )
        ax.plot([], [], color="tab:blue", label=f"{len(used)} patients: median, quartiles")
    ax.scatter(t.mean[idx], y, marker="|", s=160, color="k", zorder=4, label="mean")
    ax.set_yticks(y, [("* " if i == t.pick else "") + str(t.names[i]) for i in idx], fontsize=8)
    ax.set_xlabel("eq. (11) score (lower is better)")
    ax.set_title(f"cohort of {P}: top {len(idx)} configurations by worst case (* = pick)", fontsize=9)
    finite = t.score[idx][np.isfinite(t.score[idx])]
    if finite.size:
        ax.set_xlim(0.9 * finite.min(), 1.03 * max(finite.max(), np.nanmax(t.worst[idx])))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def plot_tornado(sens, order: np.ndarray, path: Path, top: int = 8) -> None:
    """Horizontal bars of each parameter's elasticity of the score, one panel per configuration
    (the ``top`` first of ``order``), largest magnitude at the top."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # heavy: see the module's docstring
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


def plot_optimized(trace, grid_objective: dict, final_objective: dict, path: Path) -> None:
    """Surrogate objective against iteration, one panel per topology (a line per start), with
    the exact objective of the topology's best grid design (dashed) and of the optimised
    design after re-evaluation (star)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # heavy: see the module's docstring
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
