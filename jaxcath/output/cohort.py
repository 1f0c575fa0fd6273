"""Cohort folders: each patient's run folder plus the cohort table, its summary and its figure.

``outputs/<run-id>/`` is claimed, staged and renamed like a run folder (:mod:`.staging`), so it
appears whole or not at all.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

from ..study.cohort import CohortTable, cohort_table, distinct_names

__all__ = ["write_cohort", "plot_cohort"]


def write_cohort(results, root: str | Path = "outputs", run_id: str = "", figures: bool = True,
                 folder=None) -> Path:
    """Write ``root/<run-id>/`` with ``cohort.csv``, ``cohort.json``, ``cohort.png`` and one complete
    run folder per patient; all of it appears at once or not at all.

    ``run_id`` empty means ``cohort-<time>-<random>``; ``folder`` is a
    :class:`~jaxcath.output.staging.RunFolder` claimed before the work (then ``root`` and ``run_id``
    are not used). Returns the folder's path.
    """
    from .staging import claim_run_folder

    folder = folder if folder is not None else claim_run_folder(root, run_id, prefix="cohort-")
    return folder.fill(lambda staging, name: _write_cohort_contents(results, staging, name, figures))


def folder_names(names: list[str]) -> list[str]:
    """Distinct, plain folder names for patients (``run_cohort`` names them so already; a
    library caller's ``Aorta.name`` may hold any characters)."""
    return distinct_names([re.sub(r"[^A-Za-z0-9._+-]+", "-", n).strip("-.")[:100] or "patient" for n in names])


def _best_name(r) -> str | None:
    ranked = np.nonzero(r.scores.ranked)[0]
    return str(r.batch.names[ranked[np.argmin(r.scores.rank[ranked])]]) if len(ranked) else None


def _write_cohort_contents(results, tmp: Path, run_id: str, figures: bool) -> None:
    from .rundir import trust_note, write_run

    for r, name in zip(results, folder_names([r.aorta.name for r in results])):
        write_run(r, tmp, name, figures=figures)
    t = cohort_table(results)
    _write_table(t, results, tmp / "cohort.csv")
    pick = t.pick
    summary = {
        "run_id": run_id,
        "patients": [{"name": r.aorta.name, "source": r.aorta.source, "problems": int(r.n_problems),
                      "centerline_length_mm": round(float(r.aorta.centerline_length_mm), 1),
                      "best": _best_name(r), "left_out": bool(out)} for r, out in zip(results, t.left_out)],
        "pick": None if pick < 0 else {"name": t.names[pick], "worst_score": float(t.worst[pick]),
                                       "mean_score": float(t.mean[pick])},
        "pick_rule": "lowest worst-case eq. (11) score over the patients, ties by the mean",
        "configurations_complete": int(t.complete.sum()),
        "notes": [f"{r.aorta.name}: {note}" for r in results if (note := trust_note(r))]
        + [f"{r.aorta.name}: {r.aorta.notes[-1]}; left out of the mean, the worst case and the pick"
           for r, out in zip(results, t.left_out) if out],
        "timings_s": {k: round(float(v), 3) for k, v in results[0].timings_s.items()
                      if k in ("aorta", "compile", "fit")},
    }
    (tmp / "cohort.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        plot_cohort(t, tmp / "cohort.png")


def _write_table(t: CohortTable, results, path: Path) -> None:
    pats = t.patients
    cols = (["order", "name", "family", "lengths_mm"] + [f"score_{p}" for p in pats] + [f"rank_{p}" for p in pats]
            + ["mean_score", "worst_score", "pick"])
    cfgs = results[0].batch.configurations
    with open(path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols)
        for n, i in enumerate(t.order, start=1):
            wr.writerow([n if t.complete[i] else "", t.names[i], cfgs[i].family, cfgs[i].lengths_label]
                        + ["" if out else f"{v:.6g}" for v, out in zip(t.score[i], t.left_out)]
                        + ["" if out else int(v) for v, out in zip(t.rank[i], t.left_out)]
                        + [f"{t.mean[i]:.6g}", f"{t.worst[i]:.6g}", int(i == t.pick)])


def plot_cohort(t: CohortTable, path: Path, top: int = 20) -> None:
    """Figure: the ``top`` configurations by worst case; per patient score, mean and worst."""
    from matplotlib.figure import Figure  # no pyplot: no backend switch

    idx = [i for i in t.order if t.complete[i]][:top]
    P = len(t.patients)
    fig = Figure(figsize=(8.5, 0.32 * len(idx) + 1.6))
    ax = fig.subplots()
    y = np.arange(len(idx))[::-1]
    ax.barh(y, t.worst[idx], color="0.85", label="worst case")
    markers = "osD^v<>ph*"
    for p in [p for p in range(P) if not t.left_out[p]]:
        ax.scatter(t.score[idx, p], y, s=18, marker=markers[p % len(markers)], zorder=3,
                   label=t.patients[p])
    ax.scatter(t.mean[idx], y, marker="|", s=160, color="k", zorder=4, label="mean")
    ax.set_yticks(y, [("* " if i == t.pick else "") + t.names[i] for i in idx], fontsize=8)
    ax.set_xlabel("eq. (11) score (lower is better)")
    ax.set_title(f"cohort of {P}: top {len(idx)} configurations by worst case (* = pick)", fontsize=9)
    finite = t.score[idx][np.isfinite(t.score[idx])]
    if finite.size:
        ax.set_xlim(0.9 * finite.min(), 1.03 * max(finite.max(), np.nanmax(t.worst[idx])))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
