"""The interactive plotly figures of ``report.html`` and ``cohort_report.html``: the score chart,
the 3-D view of the aorta with catheters at a position chosen with a slider, the penetration
and bending profiles, and the cohort's scores per patient.

plotly (and open3d, for decimating a large surface) is imported inside the functions that draw:
both are heavy, and ``import jaxcath`` does not load them.
"""

from __future__ import annotations

import numpy as np

from ..polyline import arc_length
from .families import LABELLED_MAX
from .html_page import _esc
from .profiles import positions_mm, problem_bending

__all__ = ["aorta_figure", "decimate_surface", "MARKED_PATIENTS"]

#: Triangle budget of the aorta surface in the 3-D view (file size).
MAX_MESH_FACES = 20_000
#: Slider steps of the 3-D view at most.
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


def _score_figure(result):
    """Every ranked configuration's score, best first, coloured by family; beyond
    :data:`~jaxcath.report.families.LABELLED_MAX` configurations the best 40 as bars and a
    box per family."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    b, s = result.batch, result.scores
    ranked = [int(i) for i in s.order if s.ranked[i]]
    large = len(b.names) > LABELLED_MAX
    shown = ranked[:40] if large else ranked
    fig = make_subplots(rows=1, cols=2, column_widths=[0.75, 0.25], horizontal_spacing=0.08) if large else go.Figure()
    row, col = (1, 1) if large else (None, None)  # the left panel; None: the one plot (plotly's default)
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
            row=row,
            col=col,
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
        row=row,
        col=col,
    )
    fig.update_yaxes(title_text="score S", rangemode="tozero", row=row, col=col)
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
#: ask for (:func:`~jaxcath.report.run_figures.make_figures`, 4 positions a configuration), so the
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
