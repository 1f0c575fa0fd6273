"""Centre line of a vessel lumen surface, from the access end to the aortic valve.

An equivalent of VMTK's ``vmtkcenterlines`` (the field's reference; compared side by side in
``benchmarks/centerline_vs_vmtk.py``) built on Open3D ray casting and SciPy, without VTK:

1. **Vessel ends.** Every flat end of the closed surface is a candidate
   (:func:`~jaxcath.anatomy.vessel_ends.candidate_ends`): the caps the repair step put on open
   ends, and the planar, disc-shaped, sharp-rimmed cut faces of any tessellation
   (:func:`~jaxcath.anatomy.vessel_ends.find_vessel_ends`), so a surface that arrives closed
   works as one that arrives open. Their faces are left out of the *wall* when distances are
   measured, so the radius is the lumen radius right up to the ends.
2. **Voxel lumen.** A regular grid (about 1 mm, coarser if it would exceed ~4 M voxels) is
   classified inside/outside by ray casting (3-ray majority vote,
   :meth:`jaxcath.meshes.scene.AortaScene.outside`); each interior voxel gets its exact distance
   to the wall (the inscribed-sphere radius) (:class:`~jaxcath.anatomy.lumen_grid.LumenGrid`).
3. **Minimal path.** Dijkstra on the 26-connected interior-voxel graph with edge cost
   ``length / (r^2 + eps)`` between the two chosen end points: the cost keeps the path on the
   ridge of the distance field (the medial axis) and out of narrow side branches.
4. **Centred ends.** Each end point moves to the centre of the lumen's cross-section through it
   (:func:`_centre_ends`), so a seed clicked beside the axis, or an oblique cut whose centroid is
   off the axis, leaves no sideways hook.
5. **Smoothing and re-centring.** The path is resampled, Gaussian-smoothed along its arc
   length (ends fixed), then re-centred a few times, coarse to fine: each point moves to the
   maximum of the exact wall distance over a disc in its normal plane (the centre of the
   maximal inscribed sphere in that cross-section), followed by a light smoothing; a last
   smoothing at 2 mm takes out the voxel-scale zigzag.
6. **Resampling** at ``spacing_mm`` by arc length; radius = wall distance at each point.

**Where the line ends.** At a flat vessel end (a cut face or a cap), half a voxel inside the end
face, at the centre of the lumen's cross-section there: the line runs the vessel's whole length,
cap to cap. With seeds, in the cross-section through each seed (normal to the vessel), at its
centre: a seed says *where along* the vessel the line ends, not where in the cross-section.
VMTK's lines instead end where the largest inscribed sphere first touches the end face, about
one lumen radius short of each cap; the benchmark reports that overhang separately.

Without seed points, the main path joins the two widest ends (the descending/abdominal end
and the aortic root; side branches are narrower), "wide" meaning the lumen radius just inside
the end, not the cap size (a cap over an oblique opening can be much wider than its vessel).
Which of the two is the valve (root) end is a vote of three cues (:func:`valve_votes`), each
of which may abstain: *branches* (the main path reaches a side-branch opening sooner from the
root: the ascending aorta is short, ~50-80 mm to the first arch branch, the descending aorta
long; clear at a factor 1.5), *arch* (the sharpest turn of the path, over 90 degrees in 80 mm,
is nearer the root; clear at a factor 1.3) and *width* (the root is wider; clear at 5%). The
majority wins, a tie goes to the arch, then the branches; the message lists every cue. One cue
alone can be fooled (a wall hole capped as a "branch", abdominal branches near the access end).

:class:`VesselEnd` and :func:`find_vessel_ends` are re-exported here. Host-side numpy /
scipy / Open3D; no JAX.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import JaxcathError
from ..meshes.scene import check_watertight
from ..polyline import arc_length, resample_polyline
from .lumen_grid import LumenGrid, voxel_size
from .valve_end import arch_apex, valve_votes
from .valve_end import choose_valve as _choose_valve
from .vessel_ends import VesselEnd, candidate_ends, find_vessel_ends

__all__ = [
    "VesselEnd",
    "CenterlineResult",
    "find_vessel_ends",
    "extract_centerline",
    "arch_apex",
    "valve_votes",
    "width_near_start",
]


@dataclass(frozen=True)
class CenterlineResult:
    """Centre line from :func:`extract_centerline`.

    Attributes
    ----------
    points : (M, 3) float64, mm
        Centre line ordered access side -> valve, equally spaced by arc length.
    radius : (M,) float64, mm
        Inscribed-sphere radius at each point: the distance to the vessel wall (the flat end
        faces are not counted as wall, so the end points carry the lumen radius, not ~0).
    message : str
        One line: which end was taken as the valve and why (or that seeds were used).
    ends : tuple of VesselEnd
        The candidate vessel ends found (or the caps given), widest cap first, with their
        ``lumen_radius``.
    access_end, valve_end : int or None
        Indices into ``ends`` of the ends used (None with seed points).
    voxel_mm : float
        Voxel size used for the minimal path, mm.
    """

    points: np.ndarray
    radius: np.ndarray
    message: str
    ends: tuple
    access_end: int | None
    valve_end: int | None
    voxel_mm: float


# --------------------------------------------------------------------------- paths
def _chain(pred: np.ndarray, src: int, dst: int) -> np.ndarray:
    """Node path src -> dst from a Dijkstra predecessor array."""
    out = [dst]
    while out[-1] != src:
        out.append(int(pred[out[-1]]))
    return np.asarray(out[::-1], np.int64)


def _branch_openings(lumen: LumenGrid, main: np.ndarray, branch_paths: list[np.ndarray]):
    """Arc length (mm, from the main path's start) where each branch path leaves the main lumen.

    A branch path (voxel nodes from the main start to a side-branch end) shares the main path
    up to the junction; it is taken to leave where it first lies farther from the main path
    than the local main radius.
    """
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled, no stub)

    p = lumen.centres[main]
    s = arc_length(_smooth(p, 2.0))  # smoothed: a raw voxel path is ~8% longer (staircase)
    tree = cKDTree(p)
    out = []
    for bp in branch_paths:
        d, j = tree.query(lumen.centres[bp])
        away = np.flatnonzero(d > 0.9 * lumen.r[main][j])
        if len(away):
            out.append(float(s[j[away[0]]]))
    return np.asarray(out), float(s[-1])


# --------------------------------------------------------------------------- smoothing
def _smooth(p: np.ndarray, sigma_pts: float) -> np.ndarray:
    """Gaussian smoothing of a polyline (n, 3) along its index, end points kept fixed.

    The polyline is extended by point reflection about each end (p[-k] = 2 p[0] - p[k]), so
    straight ends stay straight and the end points do not move.
    """
    from scipy.ndimage import gaussian_filter1d

    if sigma_pts <= 0 or len(p) < 3:
        return p.copy()
    k = min(len(p) - 1, int(np.ceil(4 * sigma_pts)))
    pad = np.concatenate([2 * p[0] - p[k:0:-1], p, 2 * p[-1] - p[-2 : -k - 2 : -1]])
    out = gaussian_filter1d(pad, sigma_pts, axis=0, mode="nearest")[k : k + len(p)]
    out[0], out[-1] = p[0], p[-1]
    return out


def _normal_frames(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (n, 3) spanning the normal plane of a polyline at each point."""
    t = np.gradient(p, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1), 1e-12)[:, None]
    ref = np.eye(3)[np.argmin(np.abs(t), axis=1)]  # the axis least aligned with t
    u = np.cross(t, ref)
    u /= np.linalg.norm(u, axis=1)[:, None]
    return u, np.cross(t, u)


def _unit_disc(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates (k,), (k,) of the points of an m x m grid over [-1, 1]^2 that lie in the
    unit disc: the candidate offsets of a cross-section search."""
    g = np.linspace(-1.0, 1.0, m)
    a, b = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    disc = a * a + b * b <= 1.0 + 1e-9
    return a[disc], b[disc]


def _recentre(lumen: LumenGrid, p: np.ndarray, rho: np.ndarray, m: int = 7) -> np.ndarray:
    """Move each interior point of p (n, 3) to the wall-distance maximum over an m x m grid on
    the disc of radius rho (n,) in its normal plane (end points stay)."""
    u, w = _normal_frames(p)
    a, b = _unit_disc(m)
    off = rho[:, None, None] * (a[None, :, None] * u[:, None, :] + b[None, :, None] * w[:, None, :])
    cand = p[:, None, :] + off  # (n, k, 3)
    d = lumen.wall_distance(cand.reshape(-1, 3)).reshape(len(p), -1)
    # candidates outside the lumen are not allowed: their wall distance means nothing
    out = lumen.scene.outside(cand.reshape(-1, 3)).reshape(d.shape)
    d[out] = -1.0
    best = cand[np.arange(len(p)), np.argmax(d, axis=1)]
    q = p.copy()
    q[1:-1] = best[1:-1]
    return q


def _centre_ends(lumen: LumenGrid, p: np.ndarray, m: int = 15) -> np.ndarray:
    """Move both end points of a path (n, 3) mm to the centre of the lumen's cross-section
    through them: the point of the plane normal to the vessel's direction there (the path's
    direction one to 2.5 lumen radii in, beyond any hook) that lies farthest from the wall,
    searched on an m x m grid over a disc as wide as the lumen near the end, then on a disc a
    fifth as wide around the best point.

    A seed clicked off the axis, or an end face whose centroid is not its inscribed-sphere
    centre (an oblique cut), would otherwise pin the line to a point beside the axis and leave
    a sideways hook in its last centimetre.
    """
    q = p.copy()
    s = arc_length(p)
    a, b = _unit_disc(m)
    at = lambda sk, x: p[int(np.argmin(np.abs(sk - x)))]
    for k, sk in ((0, s), (-1, s[-1] - s)):
        near = sk <= min(20.0, 0.25 * s[-1])
        rho = max(float(lumen.wall_distance(p[near]).max()), lumen.h)
        # the vessel's direction, read beyond the part that may hook (about one radius long)
        a1, a2 = min(rho, 0.2 * s[-1]), min(2.5 * rho, 0.4 * s[-1])
        t = at(sk, a2) - at(sk, a1)
        if np.linalg.norm(t) < 1e-9:
            continue
        u, w = _normal_frames(np.vstack([p[k] - t, p[k], p[k] + t]))
        u, w = u[1], w[1]
        best = p[k]
        for scale in (rho, 0.2 * rho):
            cand = best + scale * (a[:, None] * u + b[:, None] * w)
            d = lumen.wall_distance(cand)
            d[lumen.scene.outside(cand)] = -1.0
            best = cand[int(np.argmax(d))]
        q[k] = best
    return q


def _refine(lumen: LumenGrid, raw: np.ndarray) -> np.ndarray:
    """Smooth and re-centre a voxel path (n, 3) mm, ends included; returns a polyline with
    points ~h apart."""
    h = lumen.h
    p = _smooth(resample_polyline(raw, h), 2.0)  # sigma 2 voxels: removes the staircase
    p = _centre_ends(lumen, p)
    p = _smooth(p, 2.0)
    for frac in (0.3, 0.12, 0.05):  # coarse-to-fine search radius, fraction of the radius
        r = np.maximum(lumen.wall_distance(p), h)
        p = _recentre(lumen, p, np.maximum(frac * r, 0.25 * h))
        p = resample_polyline(_smooth(p, 1.0), h)
    # A last smoothing at 2 mm (a quarter of the lumen radius in small vessels) takes out the
    # voxel-scale zigzag the disc search leaves: on SynthAorta and the CathSim phantom it cut the
    # largest 4 mm turn from 14-21 to 12-16 degrees and moved the line 0.03 mm (toward VMTK's).
    sigma_mm = min(2.0, 0.25 * float(np.median(lumen.wall_distance(p))))
    return resample_polyline(_smooth(p, sigma_mm / h), h)


# --------------------------------------------------------------------------- main
def extract_centerline(
    vertices,
    faces,
    *,
    start=None,
    end=None,
    spacing_mm: float = 3.97,
    name: str = "mesh",
    caps: Sequence | None = None,
    voxel_mm: float | None = None,
) -> CenterlineResult:
    """Centre line of a closed lumen surface, ordered access side -> valve.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Watertight, outward-oriented lumen surface with flat ends (cut faces or planar caps).
    start, end : (3,) float, mm, optional
        Seed points (both or neither): the centre line runs from the cross-section through
        ``start`` (access side) to the one through ``end`` (valve side), ending at the centre of
        each (a seed outside the lumen is first moved to the nearest lumen point).
    spacing_mm : float, mm
        Arc-length spacing of the output points.
    name : str
        Mesh name for messages.
    caps : sequence of objects with ``.centre`` (3,) mm and ``.radius`` mm, optional
        Planar caps added by mesh repair (``.normal`` used when present); end candidates
        together with the flat cut faces of the rest of the surface
        (:func:`~jaxcath.anatomy.vessel_ends.candidate_ends`).
    voxel_mm : float, optional
        Voxel size for the minimal path (default: about 1 mm, adapted to the mesh).

    Returns
    -------
    CenterlineResult

    Raises
    ------
    JaxcathError
        An open (not watertight) surface, no or only one vessel end found (pass seeds), a seed
        far outside the lumen, the two ends not connected through the lumen, or an empty
        lumen.
    """
    from scipy.sparse.csgraph import dijkstra

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    check_watertight(v, f, name)  # inside/outside (the voxel lumen) needs a closed surface
    if (start is None) != (end is None):
        raise JaxcathError(f"{name}: give both --start and --end seed points, or neither")
    if not spacing_mm > 0:
        raise JaxcathError(f"{name}: centre-line spacing must be > 0 mm, got {spacing_mm}")
    ends = candidate_ends(v, f, caps)
    seeded = start is not None
    if not seeded and len(ends) < 2:
        hint = _suggest(v, f, name)
        raise JaxcathError(
            f"{name}: found {len(ends)} flat vessel end(s) (a planar cut face or an open end), "
            f"need 2 to choose the main path; pass --start and --end seed points (mm){hint}"
        )
    cap_faces = np.concatenate([e.face_ids for e in ends] + [np.zeros(0, np.int64)])
    r_ref = None if seeded else min(ends[0].radius, ends[1].radius)
    h = float(voxel_mm) if voxel_mm else voxel_size(v, r_ref)
    lumen = LumenGrid(v, f, cap_faces.astype(np.int64), h)
    if len(lumen.index) < 2:
        raise JaxcathError(
            f"{name}: no voxels inside the surface at {h:.2g} mm; is the mesh closed, outward-oriented and in mm?"
        )
    graph = lumen.graph()

    if seeded:
        pa, pb = (
            _seed_point(lumen, np.asarray(x, np.float64).reshape(3), name, lbl)
            for x, lbl in ((start, "start"), (end, "end"))
        )
        a, b = lumen.nearest_node(pa)[0], lumen.nearest_node(pb)[0]
        dist, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
        _check_connected(dist, b, name, pa, pb, h)
        raw = np.vstack([pa, lumen.centres[_chain(pred, a, b)], pb])
        i_acc = i_valve = None
        msg = f"{name}: centre line from the start seed ({_fmt(pa)}) to the end seed ({_fmt(pb)}) as given"
    else:
        raw, i_acc, i_valve, msg, width = _main_path(lumen, graph, ends, name)
        ends = [replace(e, lumen_radius=float(w)) for e, w in zip(ends, width)]

    gap = arc_length(raw)[-1]
    if gap < 2 * h:
        raise JaxcathError(
            f"{name}: the two ends ({_fmt(raw[0])}) and ({_fmt(raw[-1])}) are only "
            f"{gap:.1f} mm apart through the lumen; pass --start and --end seed "
            "points at the two ends of the vessel"
        )
    dense = _refine(lumen, raw)
    pts = resample_polyline(dense, spacing_mm)
    rad = lumen.wall_distance(pts)
    bad = lumen.scene.outside(pts)
    if bad.any():
        raise JaxcathError(
            f"{name}: the centre line leaves the lumen at {bad.sum()} point(s) "
            f"(first at {_fmt(pts[np.argmax(bad)])}); check the mesh for holes "
            "or self-intersections, or pass --start and --end seed points"
        )
    msg += f"; {len(pts)} points, {arc_length(pts)[-1]:.0f} mm, voxel {h:.2g} mm"
    return CenterlineResult(
        points=pts, radius=rad, message=msg, ends=tuple(ends), access_end=i_acc, valve_end=i_valve, voxel_mm=h
    )


def _suggest(v: np.ndarray, f: np.ndarray, name: str) -> str:
    """Seed points to suggest when the vessel ends cannot be found: the two lumen points
    farthest apart through the lumen (a double sweep of Dijkstra on the voxel lumen), which
    on a tube are its two ends; empty if the lumen is empty."""
    from scipy.sparse.csgraph import dijkstra

    try:
        lumen = LumenGrid(v, f, np.zeros(0, np.int64), voxel_size(v, None))
    except Exception:  # the suggestion is a courtesy: never let it hide the real message
        return ""
    if len(lumen.index) < 2:
        return ""
    graph = lumen.graph(power=0.0)  # plain lengths: the geodesic extremes
    a = b = int(np.argmax(lumen.r))
    for _ in range(2):
        d = dijkstra(graph, directed=False, indices=a)
        d[~np.isfinite(d)] = -1.0
        a, b = int(np.argmax(d)), a
    return (
        f", e.g. the two lumen points farthest apart: --start {_fmt(lumen.centres[b], ' ')} "
        f"--end {_fmt(lumen.centres[a], ' ')} (either way round; check which is the valve)"
    )


def _fmt(p, sep: str = ", ") -> str:
    return sep.join(f"{x:.1f}" for x in p)


def _seed_point(lumen: LumenGrid, seed: np.ndarray, name: str, label: str) -> np.ndarray:
    """The seed if it lies inside the lumen, else the nearest interior voxel centre (an
    error if that is far: more than 3 voxels or 5 mm)."""
    if not lumen.scene.outside(seed[None])[0]:
        return seed
    i, d = lumen.nearest_node(seed)
    if d > max(5.0, 3 * lumen.h):
        raise JaxcathError(
            f"{name}: the {label} seed ({_fmt(seed)}) mm is outside the lumen, "
            f"{d:.0f} mm from it; give a point inside the vessel (mm, the mesh's "
            "coordinates)"
        )
    return lumen.centres[i]


def _check_connected(dist, b, name, pa, pb, h) -> None:
    if not np.isfinite(dist[b]):
        raise JaxcathError(
            f"{name}: the ends at ({_fmt(pa)}) and ({_fmt(pb)}) are not connected "
            f"through the lumen at voxel size {h:.2g} mm; check the mesh for "
            "pinched or closed-off segments, or pass other seed points"
        )


def _end_point(lumen: LumenGrid, e: VesselEnd) -> tuple[np.ndarray, int]:
    """Path end point just inside a vessel end (half a voxel in from its centre), and the
    interior voxel nearest to it."""
    p = e.centre - 0.5 * lumen.h * e.normal
    if lumen.scene.outside(p[None])[0]:
        p = lumen.centres[lumen.nearest_node(p)[0]]
    return p, lumen.nearest_node(p)[0]


def _end_width(lumen: LumenGrid, nodes: np.ndarray) -> float:
    """Lumen radius (mm) just inside a vessel end: the median wall distance over 2-12 mm along
    a voxel path (node indices) that starts at the end.

    This, not the cap's equivalent radius, says how wide a vessel is: a cap over an oblique or
    irregular opening (seen on the repaired CathSim phantom: a 24 mm cap on a 5 mm vessel) can
    be far wider than the lumen behind it.
    """
    return width_near_start(lumen.r[nodes], arc_length(_smooth(lumen.centres[nodes], 2.0)))


def width_near_start(r: np.ndarray, s: np.ndarray) -> float:
    """Median of the wall distances ``r`` (n,) mm over arc lengths ``s`` (n,) mm of 2-12 mm
    (all of them if none lies there): the lumen radius just inside the path's first end."""
    win = (s >= 2.0) & (s <= 12.0)
    return float(np.median(r[win] if win.any() else r))


def _main_path(lumen: LumenGrid, graph, ends: list[VesselEnd], name: str):
    """Voxel path between the two widest ends, ordered access -> valve, with the message and
    the lumen radius near each end (NaN where unreachable)."""
    from scipy.sparse.csgraph import dijkstra

    pts, nodes = zip(*(_end_point(lumen, e) for e in ends))
    dist, pred = dijkstra(graph, directed=False, indices=nodes[0], return_predecessors=True)
    reach = [k for k in range(len(ends)) if np.isfinite(dist[nodes[k]])]
    if len(reach) < 2:
        _check_connected(dist, nodes[1], name, pts[0], pts[1], lumen.h)
    width = np.full(len(ends), np.nan)
    for k in reach[1:]:
        width[k] = _end_width(lumen, _chain(pred, nodes[0], nodes[k])[::-1])
    far = max(reach[1:], key=lambda k: dist[nodes[k]])
    width[0] = _end_width(lumen, _chain(pred, nodes[0], nodes[far]))
    a, b = sorted(reach, key=lambda k: -width[k])[:2]  # the two widest lumens
    if a != 0:
        dist, pred = dijkstra(graph, directed=False, indices=nodes[a], return_predecessors=True)
    main = _chain(pred, nodes[a], nodes[b])
    side = [k for k in reach if k not in (a, b)]
    s_open, length = _branch_openings(lumen, main, [_chain(pred, nodes[a], nodes[k]) for k in side])
    first, why = _choose_valve(
        width[a], width[b], s_open, length, len(ends) - 2, path=_smooth(lumen.centres[main], 3.0)
    )
    raw = np.vstack([pts[a], lumen.centres[main], pts[b]])
    valve, acc = (a, b) if first == 0 else (b, a)
    if first == 0:
        raw = raw[::-1]
    msg = (
        f"{name}: valve end at ({_fmt(ends[valve].centre)}) r={width[valve]:.1f} mm, access "
        f"end at ({_fmt(ends[acc].centre)}) r={width[acc]:.1f} mm (lumen radius near each "
        f"end; the two widest of {len(ends)} ends): {why}"
    )
    return raw, acc, valve, msg, width
