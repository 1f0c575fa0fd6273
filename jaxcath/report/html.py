"""``report.html`` of a run folder and ``cohort_report.html`` of a cohort folder.

One self-contained HTML file each, made with plotly: plotly.js is inlined once in the page, and
nothing else is loaded (no CDN, no web font, no image), so the file opens offline in any browser
and can be mailed as it is. A run's report holds the top-10 table in plain units (mm, degrees),
the score chart, an interactive 3-D view of the aorta with the best and the worst ranked
configuration at a position chosen with a slider, the penetration and bending profiles along the
path, and the run's notes (units and repairs, solver status counts, timings).
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..fit.solution import STATUS_NAMES
from ..polyline import arc_length
from .report import positions_mm, problem_bending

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
#: Triangle budget of the aorta surface in the 3-D view (file size).
MAX_MESH_FACES = 20_000
#: Rows of the run report's table; slider steps of the 3-D view at most.
TABLE_ROWS = 10
MAX_SLIDER_STEPS = 60
#: Up to this many patients the cohort chart marks each patient's score; beyond, a box.
MARKED_PATIENTS = 10
_FAMILY_COLORS = {1: "#1f77b4", 2: "#ff7f0e"}  # matplotlib's tab:blue, tab:orange (as the PNGs)
_OTHER_COLOR = "#7f7f7f"
_PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
_CSS = (
    "body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:1.5em auto;"
    "max-width:1300px;padding:0 1em;color:#222}h1{font-size:1.5em;margin-bottom:.2em}"
    "h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}h3{font-size:1em;margin-bottom:.3em}"
    "table{border-collapse:collapse;font-size:.9em}th,td{padding:.25em .6em;border-bottom:1px solid #eee;"
    "text-align:right}th{background:#f5f5f5}td.l,th.l{text-align:left}.sub{color:#555}.warn{color:#a00}"
    ".pick{background:#eef7ee}footer{margin-top:2.5em;padding-top:.6em;border-top:1px solid #ddd;color:#555;"
    "font-size:.85em}ul{margin-top:.3em}"
)


def _esc(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, fmt: str = ".4g") -> str:
    """A number as a table cell; an en dash where it is not finite."""
    return format(float(x), fmt) if np.isfinite(x) else "\u2013"


def _table(columns: list[str], rows: list[list], table_id: str = "", row_class=None) -> str:
    """An HTML table; the first ``left`` columns are text (left aligned), cells are escaped."""
    left = {
        k
        for k, c in enumerate(columns)
        if c in ("name", "status", "patient", "source", "best", "note", "what", "family", "lengths (mm)", "stage")
    }
    head = "".join(
        f'<th class="l">{_esc(c)}</th>' if k in left else f"<th>{_esc(c)}</th>" for k, c in enumerate(columns)
    )
    body = []
    for n, r in enumerate(rows):
        cls = f' class="{row_class(n)}"' if row_class and row_class(n) else ""
        cells = "".join(
            f'<td class="l">{_esc(v)}</td>' if k in left else f"<td>{_esc(v)}</td>" for k, v in enumerate(r)
        )
        body.append(f"<tr{cls}>{cells}</tr>")
    tid = f' id="{table_id}"' if table_id else ""
    return f"<table{tid}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _figure_html(fig, div_id: str) -> str:
    """A figure's ``<div>`` and its script (plotly.js itself is in the page's head)."""
    import plotly.io as pio

    return pio.to_html(
        fig, include_plotlyjs=False, full_html=False, div_id=div_id, config={"displaylogo": False, "responsive": True}
    )


def _page(title: str, parts: list[str]) -> str:
    """The whole page: plotly.js inline in the head (``include_plotlyjs="inline"``), then ``parts``."""
    from plotly.offline import get_plotlyjs

    from .rundir import versions

    footer = (
        f"<footer>jaxcath {_esc(versions().get('jaxcath', ''))}: research use only, not for clinical "
        "decisions. This file is self-contained and works offline (plotly.js is embedded).</footer>"
    )
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n"
        "<script>window.PlotlyConfig = {MathJaxConfig: 'local'};</script>\n"
        f"<script>{get_plotlyjs()}</script>\n</head>\n<body>\n" + "\n".join(parts) + f"\n{footer}\n</body>\n</html>\n"
    )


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


def _score_figure(result):
    """Every ranked configuration's score, best first, coloured by family; beyond
    :data:`~jaxcath.output.score_chart.LABELLED_MAX` configurations the best 40 as bars and a
    box per family."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    from .score_chart import LABELLED_MAX

    b, s = result.batch, result.scores
    ranked = [int(i) for i in s.order if s.ranked[i]]
    large = len(b.names) > LABELLED_MAX
    shown = ranked[:40] if large else ranked
    fig = make_subplots(rows=1, cols=2, column_widths=[0.75, 0.25], horizontal_spacing=0.08) if large else go.Figure()
    kw = {"row": 1, "col": 1} if large else {}
    for f in sorted({int(x) for x in b.family}):
        idx = [i for i in shown if int(b.family[i]) == f]
        if not idx:
            continue
        fig.add_trace(
            go.Bar(
                x=[str(b.names[i]) for i in idx],
                y=s.score[idx],
                name=f"family {f}",
                marker_color=_FAMILY_COLORS.get(f, _OTHER_COLOR),
                legendgroup=f"family {f}",
                customdata=np.stack([s.d_p[idx], np.degrees(s.theta[idx]), s.rank[idx]], axis=1),
                hovertemplate="%{x}<br>rank %{customdata[2]}<br>score %{y:.4g}<br>d_p %{customdata[0]:.3g}"
                " mm<br>theta %{customdata[1]:.1f} deg<extra></extra>",
            ),
            **kw,
        )
        if large:
            v = s.score[[i for i in ranked if int(b.family[i]) == f]]
            fig.add_trace(
                go.Box(
                    y=v,
                    name=f"family {f} ({len(v)})",
                    boxpoints="all",
                    jitter=0.4,
                    pointpos=0,
                    marker={"size": 3, "color": _FAMILY_COLORS.get(f, _OTHER_COLOR)},
                    legendgroup=f"family {f}",
                    showlegend=False,
                ),
                row=1,
                col=2,
            )
    n_un = len(b.names) - len(ranked)
    rotate = len(shown) > 12  # names upright only while they fit side by side
    what = (
        f"the best {len(shown)} of {len(ranked)} ranked configurations"
        if large
        else f"{len(ranked)} ranked configurations"
    )
    fig.update_layout(
        title=f"score S (eq. 11, lower is better): {what}" + (f"; {n_un} not ranked" if n_un else ""),
        height=460,
        margin={"l": 60, "r": 20, "t": 50, "b": 130 if rotate else 60},
        bargap=0.15,
        legend={"orientation": "h", "y": 1.02, "x": 1, "xanchor": "right", "yanchor": "bottom"},
    )
    fig.update_xaxes(
        categoryorder="array",
        categoryarray=[str(b.names[i]) for i in shown],
        tickangle=-90 if rotate else 0,
        tickfont={"size": 9 if rotate else 12},
        **kw,
    )
    fig.update_yaxes(title_text="score S", rangemode="tozero", **kw)
    return fig


def decimate_surface(vertices: np.ndarray, faces: np.ndarray, max_faces: int = MAX_MESH_FACES):
    """A surface for the browser: at most about ``max_faces`` triangles.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
    max_faces : int

    Returns
    -------
    vertices : (V', 3) float32, mm
    faces : (F', 3) int32
        Open3D's quadric decimation where it is installed (it keeps the shape; a large mesh is
        vertex-clustered to about three times the budget first), else every k-th face (trimesh's
        ``simplify_quadric_decimation`` needs the optional fast_simplification package).
    """
    v = np.asarray(vertices, float).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(f) > max_faces:
        try:
            import open3d as o3d

            m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
            if len(f) > 3 * max_faces:  # vertex clustering first (linear time) to ~3x the budget: 5x faster
                edge = float(np.mean(np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=-1)))
                m = m.simplify_vertex_clustering(voxel_size=max(edge, 1e-9) * np.sqrt(len(f) / (3 * max_faces)))
            d = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
            dv, df = np.asarray(d.vertices), np.asarray(d.triangles, np.int64)
            if 0 < len(df) <= max_faces and np.isfinite(dv).all():
                v, f = dv, df
            else:
                f = f[:: int(np.ceil(len(f) / max_faces))]
        except Exception:  # no open3d, or it failed on this mesh: keep every k-th face
            f = f[:: int(np.ceil(len(f) / max_faces))]
    return v.astype(np.float32), f.astype(np.int32)


#: Catheter points are recomputed in batches of this many problems: the shape the PNG figures
#: ask for (:func:`~jaxcath.output.report.make_figures`, 4 positions a configuration), so the
#: compiled program is shared (a new batch size compiles again, about 2 s).
_POINTS_BATCH = 4


def _points(result, idx: np.ndarray) -> list[np.ndarray]:
    """The catheter centre lines (P, 3) mm of problems ``idx``, in batches of :data:`_POINTS_BATCH`."""
    idx = np.asarray(idx, np.int64)
    out: list[np.ndarray] = []
    for k in range(0, len(idx), _POINTS_BATCH):
        part = idx[k : k + _POINTS_BATCH]
        pad = np.concatenate([part, np.full(_POINTS_BATCH - len(part), part[0])])
        out += list(np.asarray(result.catheter_points(pad))[: len(part)])
    return out


def aorta_figure(result):
    """The aorta surface, its centre line and the best and the worst ranked configuration's
    catheters, one position at a time (a slider over the positions along the path)."""
    import plotly.graph_objects as go

    a, b, s = result.aorta, result.batch, result.scores
    v, f = decimate_surface(a.vertices, a.faces)
    fig = go.Figure()
    fig.add_trace(
        go.Mesh3d(
            x=v[:, 0],
            y=v[:, 1],
            z=v[:, 2],
            i=f[:, 0],
            j=f[:, 1],
            k=f[:, 2],
            color="#d98c8c",
            opacity=0.25,
            name=f"aorta ({len(f):,} triangles)",
            showlegend=True,
            hoverinfo="skip",
            flatshading=False,
        )
    )
    cl = np.asarray(a.centerline, np.float32)
    fig.add_trace(
        go.Scatter3d(
            x=cl[:, 0],
            y=cl[:, 1],
            z=cl[:, 2],
            mode="lines",
            line={"color": "#b22222", "width": 2},
            name="aorta centre line",
            hoverinfo="skip",
        )
    )
    ranked = [int(i) for i in s.order if s.ranked[i] and s.positions[i] > 0]
    picks = [(ranked[0], "best", "#2ca02c")] + ([(ranked[-1], "worst", "#d62728")] if len(ranked) > 1 else [])
    pos_mm = positions_mm(result)
    rows = {ci: np.nonzero(np.asarray(result.c) == ci)[0] for ci, _, _ in picks}
    steps_j = np.unique(np.concatenate([np.asarray(result.j)[r] for r in rows.values()] + [np.zeros(0, int)]))
    if len(steps_j) > MAX_SLIDER_STEPS:
        steps_j = steps_j[np.unique(np.linspace(0, len(steps_j) - 1, MAX_SLIDER_STEPS).round().astype(int))]
    jj = np.asarray(result.j)
    have = [set(jj[r].tolist()) for r in rows.values()]
    common = [k for k, x in enumerate(steps_j.tolist()) if all(x in h for h in have)]
    first = common[-1] if common else len(steps_j) - 1  # shown first: the deepest position every catheter has
    shown: list[int] = []  # per catheter trace: its step
    for ci, label, color in picks:
        r = rows[ci][np.isin(jj[rows[ci]], steps_j)]
        for p, n in zip(_points(result, r), r):
            p = p[np.all(np.isfinite(p), axis=1)].astype(np.float32)
            k = int(np.searchsorted(steps_j, jj[n]))
            text = (
                f"{label}: {b.names[ci]} (rank {int(s.rank[ci])})<br>proximal end at {pos_mm[n]:.0f} mm<br>"
                f"d_pj {result.penetration[n]:.3g} mm\u00b2, {int(result.n_outside[n])} vertices outside"
            )
            fig.add_trace(
                go.Scatter3d(
                    x=p[:, 0],
                    y=p[:, 1],
                    z=p[:, 2],
                    mode="lines",
                    line={"color": color, "width": 7},
                    name=f"{label}: {b.names[ci]}",
                    legendgroup=label,
                    visible=k == first,
                    hovertext=text,
                    hoverinfo="text",
                )
            )
            shown.append(k)
    s_cl = arc_length(np.asarray(a.centerline, float))
    steps = [
        {"method": "restyle", "label": f"{s_cl[jj]:.0f}", "args": [{"visible": [True, True] + [k == n for k in shown]}]}
        for n, jj in enumerate(steps_j)
    ]
    ext = np.ptp(v, axis=0) if len(v) else np.ones(3)
    up = int(np.argmax(ext))  # the longest extent drawn upwards (z for the built-in aorta)
    eye = np.zeros(3)  # frontal, a little from the side (the built-in aorta: from -y)
    eye[(up + 2) % 3], eye[(up + 1) % 3], eye[up] = -1.25, -0.45, 0.1
    axis_title = {ax: f"{ax} (mm)" for ax in "xyz"}
    fig.update_layout(
        title=f"{a.name}: best and worst ranked configuration; drag to rotate, slide to move along the path",
        height=820,
        margin={"l": 0, "r": 0, "t": 50, "b": 0},
        scene={
            "aspectmode": "manual",
            "aspectratio": dict(zip("xyz", (ext / max(ext.max(), 1e-9)).tolist())),
            "xaxis": {"title": axis_title["x"]},
            "yaxis": {"title": axis_title["y"]},
            "zaxis": {"title": axis_title["z"]},
            "camera": {"up": dict(zip("xyz", np.eye(3)[up].tolist())), "eye": dict(zip("xyz", eye.tolist()))},
        },
        legend={"x": 0.01, "y": 0.98},
        sliders=[
            {
                "active": first,
                "steps": steps,
                "pad": {"t": 10, "b": 10},
                "currentvalue": {"prefix": "catheter proximal end at ", "suffix": " mm along the path"},
            }
        ]
        if steps
        else [],
    )
    return fig


def _profiles_figure(result, top: int):
    """Penetration d_pj (mm^2) and bending max_k |w_k| L_k (rad) along the path (mm), the
    ``top`` first configurations."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    b, s = result.batch, result.scores
    pos, bend = positions_mm(result), problem_bending(result)
    c = np.asarray(result.c)
    fig = make_subplots(
        rows=2,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.08,
        subplot_titles=("penetration d_pj along the path (eq. 10)", "required bending max_k L_k / R_k along the path"),
    )
    for n, ci in enumerate(s.order[:top]):
        r = np.nonzero(c == ci)[0]
        if not len(r):
            continue
        r = r[np.argsort(pos[r], kind="stable")]
        label = f"#{int(s.rank[ci])} {b.names[ci]}" if s.ranked[ci] else f"(not ranked) {b.names[ci]}"
        color = _PALETTE[n % len(_PALETTE)]
        for row, y, unit in ((1, result.penetration[r], "mm\u00b2"), (2, bend[r], "rad")):
            fig.add_trace(
                go.Scatter(
                    x=pos[r],
                    y=np.asarray(y, float),
                    mode="lines+markers",
                    name=label,
                    legendgroup=label,
                    showlegend=row == 1,
                    line={"color": color},
                    marker={"size": 4},
                    hovertemplate=f"{_esc(label)}<br>%{{x:.0f}} mm: %{{y:.4g}} {unit}<extra></extra>",
                ),
                row=row,
                col=1,
            )
    fig.update_yaxes(title_text="d_pj (mm\u00b2)", rangemode="tozero", row=1, col=1)
    fig.update_yaxes(title_text="bending (rad)", rangemode="tozero", row=2, col=1)
    fig.update_xaxes(title_text="position of the catheter's proximal end along the centre line (mm)", row=2, col=1)
    fig.update_layout(height=640, margin={"l": 60, "r": 20, "t": 60, "b": 50})
    return fig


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
    from .rundir import trust_note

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


def _cohort_figure(t, top: int = 20):
    """The ``top`` configurations by worst case: the worst case (bar), each patient's score (a
    marker each, or beyond :data:`MARKED_PATIENTS` a box per configuration) and the mean."""
    import plotly.graph_objects as go

    idx = [int(i) for i in t.order if t.complete[i]][:top]
    labels = [("* " if i == t.pick else "") + str(t.names[i]) for i in idx]
    used = [p for p in range(len(t.patients)) if not t.left_out[p]]
    fig = go.Figure(go.Bar(x=t.worst[idx], y=labels, orientation="h", marker_color="#d9d9d9", name="worst case"))
    if len(used) <= MARKED_PATIENTS:
        for n, p in enumerate(used):
            fig.add_trace(
                go.Scatter(
                    x=t.score[idx, p],
                    y=labels,
                    mode="markers",
                    name=str(t.patients[p]),
                    marker={"size": 8, "color": _PALETTE[n % len(_PALETTE)]},
                )
            )
    elif idx:
        fig.add_trace(
            go.Box(
                x=t.score[idx][:, used].reshape(-1),
                y=np.repeat(labels, len(used)),
                orientation="h",
                name=f"{len(used)} patients",
                boxpoints=False,
                marker_color="#1f77b4",
            )
        )
    fig.add_trace(
        go.Scatter(
            x=t.mean[idx],
            y=labels,
            mode="markers",
            name="mean",
            marker={"symbol": "line-ns-open", "size": 16, "color": "black", "line": {"width": 2}},
        )
    )
    fig.update_yaxes(categoryorder="array", categoryarray=labels[::-1])
    fig.update_xaxes(title_text="eq. (11) score (lower is better)")
    fig.update_layout(
        title=f"cohort of {len(t.patients)}: top {len(idx)} configurations by worst case (* = pick)",
        height=max(320, 26 * len(idx) + 140),
        margin={"l": 140, "r": 20, "t": 50, "b": 50},
        barmode="overlay",
    )
    return fig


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
    from ..study.cohort import FailedPatient, solved
    from .rundir import trust_note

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
