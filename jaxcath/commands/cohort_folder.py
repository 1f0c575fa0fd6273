"""The cohort folder's own files: ``cohort.csv`` (each configuration's eq. (11) score per patient,
its mean and its worst case), ``cohort.json`` (the patients, the pick, the notes), and with
figures ``cohort.png`` and ``cohort_report.html``; and :func:`write_cohort`, a whole cohort
folder of results computed in memory (:func:`~jaxcath.study.cohort.run_cohort`).
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

from ..output.rundir import write_run
from ..output.staging import claim_run_folder
from ..report.command_figures import plot_cohort
from ..report.html import write_cohort_report
from ..report.notes import trust_note
from ..study.cohort import CohortTable, FailedPatient, cohort_table, distinct_names, solved

__all__ = ["write_cohort", "write_cohort_files", "folder_names"]


def write_cohort(results, root: str | Path = "outputs", run_id: str = "", figures: bool = True, folder=None) -> Path:
    """Write ``root/<run-id>/`` with ``cohort.csv``, ``cohort.json``, ``cohort.png`` and one complete
    run folder per patient; all of it appears at once or not at all.

    ``run_id`` empty means ``cohort-<time>-<random>``; ``folder`` is a
    :class:`~jaxcath.output.staging.RunFolder` claimed before the work (then ``root`` and ``run_id``
    are not used). Returns the folder's path.
    """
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
    for r, name in zip(solved(results), folder_names([r.aorta.name for r in solved(results)])):
        write_run(r, tmp, name, figures=figures)
    write_cohort_files(results, tmp, run_id, figures)


def write_cohort_files(
    results, tmp: Path, run_id: str, figures: bool, timings: dict | None = None, extra: dict | None = None
) -> None:
    """``cohort.csv``, ``cohort.json``, and with ``figures`` ``cohort.png`` and ``cohort_report.html``, of the
    patients' results into ``tmp``."""
    t = cohort_table(results)
    _write_table(t, solved(results), tmp / "cohort.csv")
    pick = t.pick
    ok = solved(results)
    failed = [r for r in results if isinstance(r, FailedPatient)]
    summary = {
        "run_id": run_id,
        "patients": [
            {
                "name": r.name,
                "source": r.source,
                "problems": 0,
                "centerline_length_mm": None,
                "best": None,
                "left_out": True,
                "error": r.reason,
            }
            if isinstance(r, FailedPatient)
            else {
                "name": r.aorta.name,
                "source": r.aorta.source,
                "problems": int(r.n_problems),
                "centerline_length_mm": round(float(r.aorta.centerline_length_mm), 1),
                "best": _best_name(r),
                "left_out": bool(out),
            }
            for r, out in zip(results, t.left_out)
        ],
        "patients_failed": len(failed),
        "pick": None
        if pick < 0
        else {"name": t.names[pick], "worst_score": float(t.worst[pick]), "mean_score": float(t.mean[pick])},
        "pick_rule": "lowest worst-case eq. (11) score over the patients, ties by the mean",
        "configurations_complete": int(t.complete.sum()),
        "notes": [f"{r.aorta.name}: {note}" for r in ok if (note := trust_note(r))]
        + [
            f"{r.name}: could not be loaded, left out of the mean, the worst case and the pick: {r.reason}"
            for r in failed
        ]
        + [
            f"{r.aorta.name}: {r.aorta.notes[-1]}; left out of the mean, the worst case and the pick"
            for r, out in zip(results, t.left_out)
            if out and not isinstance(r, FailedPatient)
        ]
        + _score_note(ok),
        "timings_s": {
            k: round(float(v), 3)
            for k, v in (
                timings
                if timings is not None
                else {k: sum(float(r.timings_s.get(k, 0.0)) for r in ok) for k in ("aorta", "compile", "fit")}
            ).items()
        },
        **(extra or {}),
    }
    (tmp / "cohort.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        plot_cohort(t, tmp / "cohort.png")
        write_cohort_report(results, t, tmp)  # cohort_report.html, self-contained


def _score_note(results) -> list[str]:
    """The score weights' note (:attr:`~jaxcath.config.ScoreConfig.note`), once, if any."""
    score = getattr(getattr(results[0], "cfg", None), "score", None) if results else None
    return [score.note] if score is not None and score.note else []


def _write_table(t: CohortTable, results, path: Path) -> None:
    pats = t.patients
    cols = (
        ["order", "name", "family", "lengths_mm"]
        + [f"score_{p}" for p in pats]
        + [f"rank_{p}" for p in pats]
        + ["mean_score", "worst_score", "pick"]
    )
    cfgs = results[0].batch.configurations
    with open(path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols)
        for n, i in enumerate(t.order, start=1):
            wr.writerow(
                [n if t.complete[i] else "", t.names[i], cfgs[i].family, cfgs[i].lengths_label]
                + ["" if out else f"{v:.6g}" for v, out in zip(t.score[i], t.left_out)]
                + ["" if out else int(v) for v, out in zip(t.rank[i], t.left_out)]
                + [f"{t.mean[i]:.6g}", f"{t.worst[i]:.6g}", int(i == t.pick)]
            )
