"""Figures of a run folder, drawn from plain arrays.

Three figures summarise a catheter-design run (seed paper, Sections II-F/G
and Fig. 4):

* :func:`plot_scores` -- a Fig. 4-style bar chart of the score ``S`` (eq. 11)
  of every configuration, sorted best (lowest) first and coloured by family.
* :func:`plot_aorta_3d` -- the aorta surface, its centre line and a few
  catheter centre lines (e.g. best and worst configuration at several
  positions), in a frontal and a lateral view.
* :func:`plot_profiles` -- penetration ``d_pj`` (eq. 10) and required bending
  angle along the path, for the top configurations.

Every function takes the data as arguments (nothing is read from disk),
creates its own figure, writes a PNG to ``path`` and closes the figure, so it
is safe to call any number of times. NaN entries are skipped.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure  # no pyplot: drawing changes no backend (a notebook's stays)
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d import Axes3D
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from .families import _FAMILY_COLORS, _OTHER_COLOR, FAMILY_LABELS, LABELLED_MAX, family_handles, score_order
from .score_chart import plot_scores_large

__all__ = [
    "FAMILY_LABELS",
    "score_order",
    "decimate_mesh",
    "plot_scores",
    "family_handles",
    "plot_aorta_3d",
    "plot_profiles",
]

#: Projected size of one unit of a normalised Axes3D box (elev=0, ortho),
#: times the box-aspect norm, as a fraction of the axes side (matplotlib 3.8+).
_AX3D_UNIT = 1.03

#: Face budget of the aorta surface in :func:`plot_aorta_3d`.
MAX_PLOT_FACES = 6000


def _prepare_path(path: str | os.PathLike) -> Path:
    """Return ``path`` as a :class:`~pathlib.Path`, creating its parent folder."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def plot_scores(
    names: Sequence[str],
    families: Sequence[int],
    scores: Sequence[float],
    path: str | os.PathLike,
    title: str | None = None,
) -> None:
    """Bar chart of every configuration's score, Fig. 4 style.

    Parameters
    ----------
    names : sequence of str, shape (C,)
        Configuration acronyms, used as x tick labels.
    families : sequence of int, shape (C,)
        Family of each configuration (1 or 2); sets the bar colour. Other
        values are drawn in grey.
    scores : array_like, shape (C,)
        Score ``S`` (eq. 11); lower is better. Bars are sorted ascending.
        NaN scores are placed last with no bar (their tick label is kept).
    path : str or os.PathLike
        Output PNG file.
    title : str, optional
        Figure title.

    Notes
    -----
    The figure is 22 x 6 in at 150 dpi so that about 110 rotated tick labels
    remain legible. Beyond 150 configurations the best 40 get labelled bars and
    the rest are drawn as a distribution per family
    (:func:`~jaxcath.report.score_chart.plot_scores_large`).
    """
    names = [str(n) for n in names]
    fam = np.asarray(families).reshape(-1)
    s = np.asarray(scores, dtype=float).reshape(-1)
    if not (len(names) == fam.size == s.size):
        raise ValueError(
            f"names, families and scores must have the same length, got {len(names)}, {fam.size}, {s.size}"
        )
    out = _prepare_path(path)
    if s.size > LABELLED_MAX:
        plot_scores_large(names, fam, s, out, title)
        return
    order = score_order(s)
    c = s.size
    x = np.arange(c)
    s_sorted = s[order]
    fam_sorted = fam[order]
    colors = [_FAMILY_COLORS.get(int(f), _OTHER_COLOR) for f in fam_sorted]
    heights = np.where(np.isnan(s_sorted), 0.0, s_sorted)

    fontsize = 8 if c <= 60 else (7 if c <= 130 else 5)
    fig = Figure(figsize=(22, 6), dpi=150)
    ax = fig.subplots()
    try:
        ax.bar(x, heights, width=0.8, color=colors, edgecolor="none")
        nan_x = x[np.isnan(s_sorted)]
        finite = s_sorted[np.isfinite(s_sorted)]
        if finite.size == 0 or finite.min() >= 0.0:
            top = 1.05 * finite.max() if finite.size and finite.max() > 0 else 1.0
            ax.set_ylim(0.0, top)
        if nan_x.size:
            ax.plot(nan_x, np.zeros(nan_x.size), "x", color=_OTHER_COLOR, ms=5, clip_on=False, zorder=3)
        ax.set_xticks(x)
        ax.set_xticklabels([names[i] for i in order], rotation=90, fontsize=fontsize)
        ax.set_xlim(-0.6, c - 0.4)
        ax.set_xlabel("catheter configuration (sorted by score, best first)")
        ax.set_ylabel("score S (eq. 11)")
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        handles = family_handles(fam)
        if nan_x.size:
            handles.append(Line2D([], [], ls="none", marker="x", color=_OTHER_COLOR, label="no score (NaN)"))
        if handles:
            ax.legend(handles=handles, loc="upper left")
        if title:
            ax.set_title(title)
        fig.tight_layout()
        fig.savefig(out, dpi=150)
    finally:
        fig.clear()


def decimate_mesh(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int = MAX_PLOT_FACES
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a triangle mesh to at most about ``max_faces`` faces for plotting.

    Uses open3d vertex clustering (fast, even on 200k faces) with a voxel size
    grown until the budget is met; falls back to keeping every k-th face if
    open3d is unavailable or fails.

    Parameters
    ----------
    vertices : numpy.ndarray, shape (V, 3)
        Vertex positions.
    faces : numpy.ndarray, shape (F, 3), int
        Triangle vertex indices.
    max_faces : int, optional
        Face budget.

    Returns
    -------
    vertices : numpy.ndarray, shape (V', 3)
    faces : numpy.ndarray, shape (F', 3), int
        The reduced mesh (the input itself if already within budget).
    """
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) <= max_faces:
        return v, f
    try:
        import open3d as o3d

        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
        e = v[f[:, [1, 2, 0]]] - v[f]
        edge = float(np.mean(np.linalg.norm(e, axis=-1)))
        # Face count scales roughly with 1 / voxel^2.
        voxel = max(edge, 1e-9) * np.sqrt(len(f) / max_faces)
        for _ in range(12):
            dec = mesh.simplify_vertex_clustering(voxel_size=voxel)
            nf = len(dec.triangles)
            if 0 < nf <= max_faces:
                return np.asarray(dec.vertices), np.asarray(dec.triangles, dtype=np.int64)
            voxel *= 1.3 if nf > 0 else 0.7
    except Exception:  # pragma: no cover - depends on open3d availability
        pass
    k = int(np.ceil(len(f) / max_faces))
    return v, f[::k]


def _clean_points(points: np.ndarray) -> np.ndarray:
    """Return the rows of a (N, 3) array that contain no NaN."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return p[np.all(np.isfinite(p), axis=1)]


def plot_aorta_3d(
    aorta_vertices: np.ndarray,
    aorta_faces: np.ndarray,
    centerline: np.ndarray,
    catheters: Sequence[dict],
    path: str | os.PathLike,
    title: str | None = None,
    up: int | None = None,
) -> None:
    """Aorta surface, centre line and catheters in a frontal and a lateral view.

    Parameters
    ----------
    aorta_vertices : numpy.ndarray, shape (V, 3)
        Aorta mesh vertices in mm (z cranial).
    aorta_faces : numpy.ndarray, shape (F, 3), int
        Aorta mesh triangles; decimated to at most :data:`MAX_PLOT_FACES`
        faces before drawing.
    centerline : numpy.ndarray, shape (M, 3)
        Aorta centre line in mm, drawn as a thin red line.
    catheters : sequence of dict
        Each with keys ``"label"`` (str), ``"color"`` (matplotlib colour) and
        ``"points"`` (array (P, 3), catheter centre line in mm, proximal
        first). Drawn as thick lines with a marker at the distal tip. Several
        entries may share a label (e.g. one configuration at several
        positions); the legend has one entry per label. Rows with NaN are
        dropped.
    path : str or os.PathLike
        Output PNG file.
    title : str, optional
        Figure title.
    up : {0, 1, 2}, optional
        The coordinate drawn vertically. Default: the mesh's longest extent (z for the
        built-in aorta; a patient mesh may be in any frame). The axes are permuted cyclically,
        so the views are never mirrored.
    """
    out = _prepare_path(path)
    verts = np.asarray(aorta_vertices, float)
    if up is None:
        good = verts[np.all(np.isfinite(verts), axis=1)] if len(verts) else verts
        up = int(np.argmax(np.ptp(good, axis=0))) if len(good) else 2
    perm = [(up + 1) % 3, (up + 2) % 3, up]  # cyclic: keeps the handedness
    names = "".join("xyz"[k] for k in perm)
    aorta_vertices = verts[:, perm] if len(verts) else verts
    centerline = np.asarray(centerline, float).reshape(-1, 3)[:, perm]
    catheters = [
        dict(c, points=np.asarray(c.get("points", np.zeros((0, 3))), float).reshape(-1, 3)[:, perm]) for c in catheters
    ]
    v, f = decimate_mesh(aorta_vertices, aorta_faces)
    cl = _clean_points(centerline)
    caths = []
    for c in catheters:
        pts = _clean_points(c.get("points", np.zeros((0, 3))))
        caths.append((str(c.get("label", "")), c.get("color", "k"), pts))

    # Equal scaling: box aspect from the data ranges (all drawn geometry).
    good_v = v[np.all(np.isfinite(v), axis=1)] if len(v) else v
    clouds = [a for a in [good_v, cl] + [p for _, _, p in caths] if len(a)]
    if clouds:
        allp = np.concatenate(clouds, axis=0)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
    else:
        lo, hi = np.zeros(3), np.ones(3)
    span = np.maximum(hi - lo, 1e-6)
    pad = 0.03 * span.max()
    lo, hi = lo - pad, hi + pad
    span = hi - lo

    tris = v[f] if len(f) else np.zeros((0, 3, 3))
    if len(tris):
        tris = tris[np.all(np.isfinite(tris), axis=(1, 2))]

    # (name, elev, azim, index of the depth axis, index of the horizontal axis)
    views = [("frontal", 0.0, -90.0, 1, 0), ("lateral", 0.0, 0.0, 0, 1)]
    # Layout in inches. Both panels share one mm-to-inch scale ``k``: the
    # frontal box is x-span wide, the lateral one y-span wide, both z-span
    # high. An orthographic Axes3D draws a unit of its (normalised) box at
    # about _AX3D_UNIT * side / |box aspect| of a square axes' side, so each
    # view gets a square axes of side ``side`` centred on its panel; the
    # squares may overlap (transparent backgrounds) or leave the figure.
    k = min(6.5 / span[2], 14.0 / (span[0] + span[1]))
    w1, w2, h = k * span[0], k * span[1], k * span[2]
    side = k * float(np.linalg.norm(span)) / _AX3D_UNIT
    left, gap, right, bottom, top = 1.0, 1.4, 0.4, 1.25, 0.8
    fig_w = max(8.0, left + w1 + gap + w2 + right)
    fig_h = bottom + h + top
    x0 = left + 0.5 * (fig_w - (left + w1 + gap + w2 + right))
    centres = [x0 + 0.5 * w1, x0 + w1 + gap + 0.5 * w2]
    cy = bottom + 0.5 * h
    fig = Figure(figsize=(fig_w, fig_h), dpi=150)
    try:
        legend_handles: dict[str, Line2D] = {}
        for i, (vname, elev, azim, depth, horiz) in enumerate(views):
            rect = ((centres[i] - 0.5 * side) / fig_w, (cy - 0.5 * side) / fig_h, side / fig_w, side / fig_h)
            ax = fig.add_axes(rect, projection="3d", proj_type="ortho")
            assert isinstance(ax, Axes3D)  # projection="3d" (add_axes is annotated as returning Axes)
            ax.set_facecolor("none")
            if len(tris):
                poly = Poly3DCollection(
                    tris,
                    facecolor=(0.85, 0.55, 0.55, 0.12),
                    edgecolor=(0.6, 0.3, 0.3, 0.05),
                    linewidths=0.2,
                )
                ax.add_collection3d(poly)
            if len(cl):
                ax.plot(cl[:, 0], cl[:, 1], cl[:, 2], color="red", lw=0.8)
                legend_handles.setdefault("aorta centre line", Line2D([], [], color="red", lw=0.8))
            for label, color, pts in caths:
                if not len(pts):
                    continue
                ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=color, lw=3, solid_capstyle="round")
                ax.scatter(
                    pts[-1:, 0],
                    pts[-1:, 1],
                    pts[-1:, 2],
                    color=color,
                    s=30,
                    marker="o",
                    edgecolors="k",
                    linewidths=0.5,
                    depthshade=False,
                )
                legend_handles.setdefault(
                    label,
                    Line2D(
                        [], [], color=color, lw=3, marker="o", markersize=5, markeredgecolor="k", markeredgewidth=0.5
                    ),
                )
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_box_aspect(tuple(span / span.max()))
            ax.view_init(elev=elev, azim=azim)
            # Horizontal axis label as figure text (3-D label offsets scale
            # with the box and collide with the tick labels on flat boxes).
            ax.set_xlabel("")
            ax.set_ylabel("")
            fig.text(
                centres[i] / fig_w, (bottom - 0.62) / fig_h, f"{names[horiz]} [mm]", ha="center", va="top", fontsize=10
            )
            ax.set_zlabel(f"{names[2]} [mm]", labelpad=16)
            # The depth axis is seen edge-on: hide its ticks; space the others.
            (ax.set_xticks, ax.set_yticks)[depth]([])
            (ax.xaxis, ax.yaxis)[horiz].set_major_locator(
                MaxNLocator(nbins=max(2, int((w1, w2)[i] / 0.5)), steps=[1, 2, 2.5, 5, 10])
            )
            ax.zaxis.set_major_locator(MaxNLocator(nbins=max(2, int(h / 0.7)), steps=[1, 2, 2.5, 5, 10]))
            fig.text(
                centres[i] / fig_w, (bottom + h + 0.25) / fig_h, f"{vname} view", ha="center", va="bottom", fontsize=11
            )
            ax.tick_params(labelsize=7)
        if legend_handles:
            fig.legend(
                list(legend_handles.values()),
                list(legend_handles.keys()),
                loc="lower center",
                ncol=min(len(legend_handles), 3),
                fontsize=9,
                frameon=False,
                bbox_to_anchor=(0.5, 0.0),
            )
        if title:
            fig.suptitle(title, y=1.0 - 0.1 / fig_h, va="top")
        fig.savefig(out, dpi=150)
    finally:
        fig.clear()


def _as_list_of_arrays(x, n: int, name: str) -> list[np.ndarray]:
    """Validate a list of ``n`` 1-D arrays."""
    arrs = [np.asarray(a, dtype=float).reshape(-1) for a in x]
    if len(arrs) != n:
        raise ValueError(f"{name} has {len(arrs)} entries, expected {n}")
    return arrs


def plot_profiles(
    position_mm: Sequence[np.ndarray],
    penetration: Sequence[np.ndarray],
    bending: Sequence[np.ndarray],
    labels: Sequence[str],
    path: str | os.PathLike,
    title: str | None = None,
) -> None:
    """Penetration and required bending angle along the path.

    Parameters
    ----------
    position_mm : sequence of array_like, each shape (J_c,)
        Arc length (mm) of the catheter's proximal end along the aorta centre
        line, one array per configuration.
    penetration : sequence of array_like, each shape (J_c,)
        Penetration ``d_pj`` (eq. 10) at each position.
    bending : sequence of array_like, each shape (J_c,)
        Required bending angle ``max_k L_k / R_k`` (rad) at each position.
    labels : sequence of str
        Configuration names, one per curve (e.g. the top configurations).
    path : str or os.PathLike
        Output PNG file.
    title : str, optional
        Figure title.

    Notes
    -----
    Both panels are linear in y, so all-zero penetration is a flat line.
    Points where the position or the value is NaN are skipped; each curve is
    drawn in order of increasing position.
    """
    labels = [str(s) for s in labels]
    n = len(labels)
    pos = _as_list_of_arrays(position_mm, n, "position_mm")
    pen = _as_list_of_arrays(penetration, n, "penetration")
    ben = _as_list_of_arrays(bending, n, "bending")
    out = _prepare_path(path)

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    fig = Figure(figsize=(11, 7), dpi=150)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    try:
        for i in range(n):
            color = cmap(i % cmap.N)
            for ax, vals in ((ax1, pen[i]), (ax2, ben[i])):
                m = min(pos[i].size, vals.size)
                xs, ys = pos[i][:m], vals[:m]
                ok = np.isfinite(xs) & np.isfinite(ys)
                xs, ys = xs[ok], ys[ok]
                o = np.argsort(xs, kind="stable")
                ax.plot(xs[o], ys[o], color=color, lw=1.4, marker="." if xs.size < 60 else None, ms=4, label=labels[i])
        ax1.set_ylabel("penetration $d_{p,j}$ [mm$^2$] (eq. 10)")
        ax2.set_ylabel(r"bending $\max_k L_k/R_k$ [rad]")
        ax2.set_xlabel("position of catheter proximal end along aorta centre line [mm]")
        for ax, arrs in ((ax1, pen), (ax2, ben)):
            ax.grid(alpha=0.3)
            finite = np.concatenate([a[np.isfinite(a)] for a in arrs] + [np.zeros(0)])
            if finite.size == 0 or finite.min() >= 0.0:
                # Non-negative data (the usual case): start the axis at 0 and
                # keep an all-zero curve visible just above the bottom edge.
                top = 1.05 * finite.max() if finite.size and finite.max() > 0 else 1.0
                ax.set_ylim(-0.02 * top, top)
        ax1.set_title("penetration along the path")
        ax2.set_title("required bending angle along the path")
        if n:
            ax1.legend(fontsize=8, ncol=2 if n > 5 else 1, loc="upper left")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(out, dpi=150)
    finally:
        fig.clear()
