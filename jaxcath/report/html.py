"""``report.html`` of a run folder and ``cohort_report.html`` of a cohort folder.

One self-contained HTML file each, made with plotly: plotly.js is inlined once in the page, and
nothing else is loaded (no CDN, no web font, no image), so the file opens offline in any browser
and can be mailed as it is. A run's report holds the top-10 table in plain units (mm, degrees),
the score chart, an interactive 3-D view of the aorta with the best and the worst ranked
configuration at a position chosen with a slider, the penetration and bending profiles along the
path, and the run's notes (units and repairs, solver status counts, timings).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fit.solution import STATUS_NAMES
from ..study.cohort import FailedPatient, solved
from .html_figures import (
    MARKED_PATIENTS,
    _cohort_figure,
    _profiles_figure,
    _score_figure,
    aorta_figure,
    decimate_surface,
)
from .html_page import _esc, _figure_html, _num, _page, _table
from .notes import trust_note
from .profiles import problem_bending

__all__ = [
    "REPORT_NAME",
    "COHORT_REPORT_NAME",
    "write_report",
    "write_cohort_report",
    "aorta_figure",
    "top_rows",
    "problem_bending",
    "decimate_surface",
]

#: File names of the reports.
REPORT_NAME = "report.html"
COHORT_REPORT_NAME = "cohort_report.html"
#: Rows of the run report's table.
TABLE_ROWS = 10


def _status_note(s, i: int) -> str:
    n_bad, n_pos = int(s.problems_failed[i]), int(s.positions[i])
    if n_bad:
        return f"not ranked: {n_bad} failed fits"
    return "not ranked: no positions (longer than the aorta)" if n_pos == 0 else "ranked"


def top_rows(result, n: int = TABLE_ROWS) -> list[dict]:
    """The report's table: the ``n`` first configurations of the ranking (the unranked after the
    ranked), in plain units.

    Returns
    -------
    list of dict
        ``rank`` (int, or ``None`` when not ranked), ``name``, ``family``, ``lengths_mm`` (str,
        actuators proximal to distal), ``positions``, ``d_p_mm`` (eq. 10-11, mm), ``theta_deg``
        (the largest bending angle max_k L_k / R_k,min, degrees), ``score`` (eq. 11),
        ``outside`` (catheter-mesh vertices outside the wall, summed over the positions) and
        ``status`` (``ranked`` or why not).
    """
    b, s = result.batch, result.scores
    C = len(b.names)
    outside = np.bincount(np.asarray(result.c, int), weights=np.asarray(result.n_outside, float), minlength=C)
    rows = []
    for i in s.order[:n]:
        cfg = b.configurations[i]
        rows.append(
            {
                "rank": int(s.rank[i]) if s.ranked[i] else None,
                "name": str(b.names[i]),
                "family": int(b.family[i]),
                "lengths_mm": cfg.lengths_label,
                "positions": int(s.positions[i]),
                "d_p_mm": float(s.d_p[i]),
                "theta_deg": float(np.degrees(s.theta[i])),
                "score": float(s.score[i]),
                "outside": int(outside[i]),
                "status": _status_note(s, int(i)),
            }
        )
    return rows


def _status_table(result) -> str:
    rows = [
        [name, int(np.sum(result.status == k)), int(np.sum(result.lane_status == k))]
        for k, name in STATUS_NAMES.items()
    ]
    return _table(["status", "problems", "solver lanes"], rows, "status-counts")


def write_report(result, folder: str | Path, timings: dict | None = None) -> Path:
    """Write ``folder/report.html`` for a sweep and return its path.

    Parameters
    ----------
    result : SweepResult
        The sweep (:class:`~jaxcath.study.sweep.SweepResult`; a run folder read back with
        :func:`~jaxcath.output.load.load_run` works too).
    folder : str or Path
        An existing folder (the run folder, or its staging folder while it is written).
    timings : dict, optional
        Stage name -> seconds for the notes (default ``result.timings_s``; ``write_contents``
        passes the run folder's, with the writing stages).

    Returns
    -------
    Path
        The report: one HTML file, plotly.js inline, no network needed to open it.
    """
    a, b, s, cfg = result.aorta, result.batch, result.scores, result.cfg
    n_ranked = int(np.sum(s.ranked))
    parts = [
        f"<h1>{_esc(a.name)}: catheter design report</h1>",
        f'<p class="sub">anatomy {_esc(a.source or "builtin")}; centre line '
        f"{a.centerline_length_mm:.1f} mm, {len(a.centerline)} points; {len(b.names):,} configurations "
        f"({n_ranked:,} ranked), {result.n_problems:,} problems, {int(result.n_lanes):,} solver lanes; "
        f"score S = {cfg.score.alpha:g} d_p / max d_p + {cfg.score.beta:g} theta / max theta (eq. 11)</p>",
    ]
    if note := trust_note(result):
        parts.append(f'<p class="warn">{_esc(note)}</p>')
    rows = top_rows(result)
    parts.append(f"<h2>The {len(rows)} best configurations</h2>")
    parts.append(
        _table(
            [
                "rank",
                "name",
                "family",
                "lengths (mm)",
                "positions",
                "d_p (mm)",
                "theta (deg)",
                "score",
                "vertices outside",
                "status",
            ],
            [
                [
                    "\u2013" if r["rank"] is None else r["rank"],
                    r["name"],
                    r["family"],
                    r["lengths_mm"],
                    r["positions"],
                    _num(r["d_p_mm"]),
                    _num(r["theta_deg"], ".1f"),
                    _num(r["score"]),
                    f"{r['outside']:,}",
                    r["status"],
                ]
                for r in rows
            ],
            "top-table",
        )
    )
    parts.append(
        '<p class="sub">d_p = sqrt(sum_j d_pj), the penetration of the catheter mesh into the wall over all '
        "positions (eq. 10-11); theta = the largest bending angle L_k / R_k,min over the actuators; vertices "
        "outside: catheter-mesh vertices outside the wall, summed over the positions.</p>"
    )
    if n_ranked:
        parts += [
            "<h2>Scores</h2>",
            _figure_html(_score_figure(result), "score-chart"),
            "<h2>3-D view</h2>",
            _figure_html(aorta_figure(result), "aorta-3d"),
            f"<h2>Along the path: the {min(cfg.output.top, len(b.names))} best configurations</h2>",
            _figure_html(_profiles_figure(result, cfg.output.top), "profiles"),
        ]
    else:
        parts.append('<p class="warn">No configuration is ranked: no chart, no 3-D view.</p>')
    notes = list(a.notes) or ["no conversion or repair (the anatomy was used as it is)"]
    times = dict(result.timings_s if timings is None else timings)
    parts += ["<h2>Notes</h2>"] + (
        [f'<h3>Score weights</h3><p class="warn">{_esc(cfg.score.note)}</p>'] if cfg.score.note else []
    )
    parts += [
        "<h3>Anatomy: units, repairs, centre line</h3>",
        "<ul>" + "".join(f"<li>{_esc(n)}</li>" for n in notes) + "</ul>",
        "<h3>Solver status</h3>",
        _status_table(result),
        "<h3>Timings</h3>",
        _table(["stage", "seconds"], [[k, _num(v, ".3f")] for k, v in times.items()], "timings"),
    ]
    html_text = _page(f"jaxcath report: {a.name}", parts)
    path = Path(folder) / REPORT_NAME
    path.write_text(html_text, encoding="utf-8")
    return path


def write_cohort_report(results, table, folder: str | Path) -> Path:
    """Write ``folder/cohort_report.html`` for a cohort and return its path.

    Parameters
    ----------
    results : list of SweepResult
        One per patient, in the order of ``table.patients``.
    table : CohortTable
        :func:`~jaxcath.study.cohort.cohort_table` of ``results``: ``score`` (C, P) eq. (11),
        ``mean``, ``worst`` (C,), ``complete``, ``order``, ``pick``, ``left_out`` (P,).
    folder : str or Path
        An existing folder (the cohort folder, or its staging folder).

    Returns
    -------
    Path
        The report: the pick, the top configurations by worst case with each patient's score,
        the patients and their notes; one self-contained HTML file.
    """
    t = table
    P, cfgs = len(t.patients), solved(results)[0].batch.configurations
    parts = [
        f"<h1>Cohort of {P} patients: catheter design report</h1>",
        f'<p class="sub">{len(t.names):,} configurations, {int(np.sum(t.complete)):,} that every patient can '
        "take; the pick is the lowest worst-case eq. (11) score over the patients (ties: the lowest mean)</p>",
    ]
    if t.pick >= 0:
        ranks = ", ".join(f"{p}: #{int(r)}" for p, r, out in zip(t.patients, t.rank[t.pick], t.left_out) if not out)
        parts.append(
            f'<p id="pick" class="pick"><b>Pick: {_esc(t.names[t.pick])}</b> (worst case '
            f"{t.worst[t.pick]:.4g}, mean {t.mean[t.pick]:.4g}; rank per patient {_esc(ranks)})</p>"
        )
    else:
        parts.append('<p id="pick" class="warn">No pick: no configuration has a score for every patient.</p>')
    idx = [int(i) for i in t.order if t.complete[i]][:TABLE_ROWS]
    per = P <= MARKED_PATIENTS
    cols = ["order", "name", "family", "lengths (mm)", "worst", "mean"] + ([str(p) for p in t.patients] if per else [])
    rows = [
        [n + 1, t.names[i], cfgs[i].family, cfgs[i].lengths_label, _num(t.worst[i]), _num(t.mean[i])]
        + ([_num(v) if not out else "left out" for v, out in zip(t.score[i], t.left_out)] if per else [])
        for n, i in enumerate(idx)
    ]
    parts += [
        f"<h2>The {len(idx)} best configurations by worst case</h2>",
        _table(cols, rows, "cohort-table", row_class=lambda n: "pick" if idx[n] == t.pick else ""),
    ]
    if idx:
        parts += ["<h2>Scores per patient</h2>", _figure_html(_cohort_figure(t), "cohort-chart")]
    prow = []
    for r, out in zip(results, t.left_out):
        if isinstance(r, FailedPatient):
            prow.append([r.name, r.source, "0", "\u2013", "\u2013", "left out: could not be loaded"])
            continue
        ranked = np.nonzero(r.scores.ranked)[0]
        best = str(r.batch.names[ranked[np.argmin(r.scores.rank[ranked])]]) if len(ranked) else "\u2013"
        prow.append(
            [
                r.aorta.name,
                r.aorta.source,
                f"{r.n_problems:,}",
                f"{r.aorta.centerline_length_mm:.1f}",
                best,
                "left out: no positions" if out else "",
            ]
        )
    parts += [
        "<h2>Patients</h2>",
        _table(["patient", "source", "problems", "centre line (mm)", "best", "note"], prow, "patients"),
        "<h2>Notes per patient</h2>",
    ]
    for r, out in zip(results, t.left_out):
        if isinstance(r, FailedPatient):
            parts.append(
                f"<h3>{_esc(r.name)}</h3><ul><li>could not be loaded, left out of the mean, the worst case "
                f"and the pick: {_esc(r.reason)}</li></ul>"
            )
            continue
        lines = list(r.aorta.notes) + ([trust_note(r)] if trust_note(r) else [])
        lines += ["left out of the mean, the worst case and the pick (no positions)"] if out else []
        parts.append(
            f"<h3>{_esc(r.aorta.name)}</h3><ul>"
            + "".join(f"<li>{_esc(x)}</li>" for x in lines or ["no conversion or repair"])
            + "</ul>"
        )
    path = Path(folder) / COHORT_REPORT_NAME
    path.write_text(_page(f"jaxcath cohort report ({P} patients)", parts), encoding="utf-8")
    return path
