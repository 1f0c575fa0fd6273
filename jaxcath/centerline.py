"""Centre line of a vessel lumen surface, from the access end to the aortic valve.

VMTK (the field's reference, ``vmtkcenterlines``) is not installable in this environment, so
this is an equivalent built on Open3D ray casting and SciPy:

1. **Vessel ends.** Flat end faces are found as planar, disc-shaped, sharp-rimmed patches of
   coplanar triangles (:func:`find_vessel_ends`), or taken from the ``caps`` the repair step
   added. Their faces are left out of the *wall* when distances are measured, so the radius is
   the lumen radius right up to the ends.
2. **Voxel lumen.** A regular grid (about 1 mm, coarser if it would exceed ~4 M voxels) is
   classified inside/outside by ray casting (3-ray majority vote,
   :meth:`jaxcath.penetration.AortaScene.outside`); each interior voxel gets its exact distance
   to the wall (the inscribed-sphere radius).
3. **Minimal path.** Dijkstra on the 26-connected interior-voxel graph with edge cost
   ``length / (r^2 + eps)`` between the two chosen end points: the cost keeps the path on the
   ridge of the distance field (the medial axis) and out of narrow side branches.
4. **Smoothing and re-centring.** The voxel path is resampled, Gaussian-smoothed along its arc
   length (ends fixed), then re-centred a few times, coarse to fine: each point moves to the
   maximum of the exact wall distance over a disc in its normal plane (the centre of the
   maximal inscribed sphere in that cross-section), followed by a light smoothing.
5. **Resampling** at ``spacing_mm`` by arc length; radius = wall distance at each point.

Without seed points, the main path joins the two widest ends (the descending/abdominal end
and the aortic root; side branches are narrower), "wide" meaning the lumen radius just inside
the end, not the cap size (a cap over an oblique opening can be much wider than its vessel).
The valve (root) end is the one from which the main path reaches a side-branch opening sooner
(the ascending aorta is short, ~50-80 mm to the first arch branch; the descending aorta is
long); with no side branches, or when the two distances are within a factor 1.5, the wider end
is the root.

Host-side numpy / scipy / Open3D; no JAX.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from .aorta import arc_length, resample_polyline
from .errors import JaxcathError

__all__ = ["VesselEnd", "CenterlineResult", "find_vessel_ends", "extract_centerline"]

_MAX_VOXELS = 4_000_000  # keeps occupancy + Dijkstra within a few seconds on 2 cores
_RATIO_CLEAR = 1.5  # branch-distance ratio above which the branch rule decides the valve end


@dataclass(frozen=True)
class VesselEnd:
    """A flat vessel end (a cut face of the lumen surface or a repair cap).

    Attributes
    ----------
    centre : (3,) float64, mm
        Area-weighted centroid of the end face.
    normal : (3,) float64
        Unit outward normal (pointing out of the lumen).
    radius : float, mm
        Equivalent radius ``sqrt(area / pi)``.
    area : float, mm^2
    face_ids : (k,) int64
        Indices of the triangles forming the end face (empty if unknown).
    lumen_radius : float, mm
        Lumen radius just inside the end (median inscribed radius 2-12 mm along the path in),
        filled in by :func:`extract_centerline` without seeds (NaN otherwise, or when the end
        is not connected to the others). This is the width used to pick the main ends.
    """

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    area: float
    face_ids: np.ndarray = field(repr=False)
    lumen_radius: float = float("nan")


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


# --------------------------------------------------------------------------- vessel ends
def _face_geometry(v: np.ndarray, f: np.ndarray):
    """Unit normals (F, 3), areas (F,) mm^2 and centroids (F, 3) mm of triangles."""
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    dbl = np.linalg.norm(cr, axis=1)
    n = cr / np.maximum(dbl, 1e-300)[:, None]
    return n, 0.5 * dbl, v[f].mean(axis=1)


def _edge_faces(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of faces (E, 2) sharing an edge, and that edge's two vertices (E, 2).

    On a closed manifold mesh each edge gives one pair; a non-manifold edge shared by k faces
    gives k - 1 pairs of consecutive faces, which is enough for grouping.
    """
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(len(f)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, fid = e[order], fid[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    i = np.flatnonzero(same)
    return np.stack([fid[i], fid[i + 1]], axis=1), e[i]


def find_vessel_ends(vertices, faces, *, angle_deg: float = 2.0, min_disc: float = 0.4,
                     min_radius_mm: float = 0.5) -> list[VesselEnd]:
    """Flat vessel ends of a closed lumen surface: planar disc-shaped patches with a sharp rim.

    Triangles sharing an edge are grouped when their normals agree within ``angle_deg``. A
    group is a vessel end when it is planar (every vertex within 2% of its equivalent radius of
    the fitted plane), disc-like (area >= ``min_disc`` * pi * R_max^2, R_max the farthest rim
    vertex from the centroid: a circle gives 1, wall strips of a coarse tube give ~0), has at
    least 6 rim vertices, and meets the wall at a sharp rim all round (90% of the neighbouring
    wall faces at more than 45 deg to the end plane: an end cut up to 45 deg oblique), which
    rejects flat spots and facets of a coarse wall (there the surface continues in-plane on
    some side).

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Outward-oriented triangles.

    Returns
    -------
    list of VesselEnd, widest first.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n, area, cen = _face_geometry(v, f)
    pairs, _ = _edge_faces(f)
    dots = np.einsum("ij,ij->i", n[pairs[:, 0]], n[pairs[:, 1]])
    flat = dots > np.cos(np.deg2rad(angle_deg))
    g = coo_matrix((np.ones(flat.sum()), (pairs[flat, 0], pairs[flat, 1])), shape=(len(f),) * 2)
    ncomp, label = connected_components(g, directed=False)
    counts = np.bincount(label, minlength=ncomp)
    patch_area = np.bincount(label, weights=area, minlength=ncomp)
    # most groups are the 1-2 triangles of a wall quad: drop the small ones before testing
    keep = (counts >= 4) & (patch_area >= np.pi * min_radius_mm**2)
    ends = []
    order = np.argsort(label, kind="stable")
    first = np.concatenate([[0], np.cumsum(counts)])
    for c in np.flatnonzero(keep):
        ids = order[first[c]:first[c + 1]]
        end = _patch_as_end(v, f, n, area, cen, pairs, ids, min_disc, min_radius_mm)
        if end is not None:
            ends.append(end)
    return sorted(ends, key=lambda e: -e.radius)


def _patch_as_end(v, f, n, area, cen, pairs, ids, min_disc, min_radius_mm):
    """A :class:`VesselEnd` from the planar patch of faces ``ids`` if it passes the end tests,
    else None."""
    a = area[ids]
    tot = float(a.sum())
    radius = np.sqrt(tot / np.pi)
    if radius < min_radius_mm:
        return None
    normal = (n[ids] * a[:, None]).sum(axis=0)
    normal /= np.linalg.norm(normal)
    centre = (cen[ids] * a[:, None]).sum(axis=0) / tot
    pv = np.unique(f[ids])
    if np.abs((v[pv] - centre) @ normal).max() > 0.02 * radius:
        return None  # curved (a slowly turning wall region), not a flat cut
    # rim: edges of the patch with a face outside it on the other side
    member = np.zeros(len(f), bool)
    member[ids] = True
    inside = member[pairs]
    rim = inside[:, 0] ^ inside[:, 1]
    rim_pairs = pairs[rim]
    outer = np.where(inside[rim, 0], rim_pairs[:, 1], rim_pairs[:, 0])
    rim_verts = np.unique(f[np.where(inside[rim, 0], rim_pairs[:, 0], rim_pairs[:, 1])])
    rim_verts = np.intersect1d(rim_verts, np.unique(f[outer]))
    if len(rim_verts) < 6:
        return None
    r_max = np.linalg.norm(v[rim_verts] - centre, axis=1).max()
    if tot < min_disc * np.pi * r_max**2:
        return None
    if np.quantile(np.abs(n[outer] @ normal), 0.9) > np.cos(np.deg2rad(45.0)):
        # the surface continues past part of the rim: a flat spot or facet, not a cut end
        return None
    return VesselEnd(centre=centre, normal=normal, radius=float(radius), area=tot, face_ids=ids)


def _ends_from_caps(v, f, caps) -> list[VesselEnd]:
    """:class:`VesselEnd` objects for caps given as objects with ``.centre`` and ``.radius``
    (``.normal``, ``.n_boundary`` and ``.face_ids`` used when present).

    The cap's triangles are left out of the wall, so they must be known: from ``.face_ids``;
    else from the face order of :func:`jaxcath.repair.repair_mesh` (input faces first, then
    the caps loop after loop, each a fan of ``n_boundary`` triangles or an ear clipping of
    ``n_boundary - 2``), accepted only if each group is a disc bounded by ``n_boundary``
    edges; else as the near-coplanar triangles near the centre (exact for planar caps).
    """
    n, area, cen = _face_geometry(v, f)
    groups = _cap_groups_from_order(v, f, caps)
    out = []
    for k, cap in enumerate(caps):
        c = np.asarray(cap.centre, np.float64).reshape(3)
        r = float(cap.radius)
        nrm = getattr(cap, "normal", None)
        if getattr(cap, "face_ids", None) is not None:
            ids = np.asarray(cap.face_ids, np.int64)
        elif groups is not None:
            ids = groups[k]
        else:
            near = np.linalg.norm(cen - c, axis=1) < 1.2 * r
            if nrm is None and near.any():
                nrm = (n[near] * area[near, None]).sum(axis=0)
            nrm = _unit(nrm)
            # loose tolerances: a cap fitted to a slightly non-planar rim is only nearly flat
            ids = np.flatnonzero(near & (np.abs((cen - c) @ nrm) < 0.1 * r)
                                 & (np.abs(n @ nrm) > np.cos(0.17)))
        if nrm is None:
            nrm = (n[ids] * area[ids, None]).sum(axis=0) if len(ids) else None
        nrm = _unit(nrm)
        if len(ids) and (n[ids] @ nrm) @ area[ids] < 0:  # make the normal point outward
            nrm = -nrm
        out.append(VesselEnd(centre=c, normal=nrm, radius=r, area=float(area[ids].sum()),
                             face_ids=ids))
    return sorted(out, key=lambda e: -e.radius)


def _unit(x) -> np.ndarray:
    """Unit 3-vector (``+z`` for None or zero)."""
    x = np.asarray(x if x is not None else [0.0, 0.0, 1.0], np.float64).reshape(3)
    nx = np.linalg.norm(x)
    return x / nx if nx > 0 else np.array([0.0, 0.0, 1.0])


def _cap_groups_from_order(v, f, caps) -> list[np.ndarray] | None:
    """Face indices of each cap, read from the tail of the face list (repair's order), or None
    if the caps lack ``n_boundary`` or any group fails the disc check."""
    nb = [getattr(c, "n_boundary", None) for c in caps]
    if not caps or any(b is None for b in nb):
        return None
    groups = [None] * len(caps)
    stop = len(f)
    for k in range(len(caps) - 1, -1, -1):  # walk back from the last cap
        b = int(nb[k])
        fan_ok = False
        if stop - b >= 0 and b >= 3:  # a fan: b triangles sharing the centre vertex
            t = f[stop - b:stop]
            shared = set(t[0].tolist()).intersection(*(set(row.tolist()) for row in t[1:]))
            centre = np.asarray(caps[k].centre, np.float64)
            fan_ok = any(np.allclose(v[i], centre, atol=1e-9) for i in shared)
        size = b if fan_ok else max(1, b - 2)
        ids = np.arange(stop - size, stop)
        if stop - size < 0 or _boundary_edge_count(f[ids]) != b:
            return None
        groups[k] = ids
        stop -= size
    return groups


def _boundary_edge_count(t: np.ndarray) -> int:
    """Number of edges used by exactly one of the triangles t (k, 3)."""
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(e, axis=0, return_counts=True)
    return int((cnt == 1).sum())


# --------------------------------------------------------------------------- lumen grid
class _Lumen:
    """Voxelised lumen with exact wall distances, and the wall-distance query.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
    cap_faces : (k,) int
        Triangles that close the vessel ends: part of the inside test, not of the wall.
    h : float
        Voxel size, mm.
    """

    def __init__(self, vertices, faces, cap_faces, h: float):
        import open3d as o3d

        from .penetration import AortaScene

        self._o3d = o3d
        self.scene = AortaScene(vertices, faces)
        wall = np.ones(len(faces), bool)
        wall[cap_faces] = False
        if not wall.any():
            wall[:] = True
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, np.float32))
        mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, np.int32)[wall])
        self.wall = o3d.t.geometry.RaycastingScene()
        self.wall.add_triangles(mesh)

        self.h = h
        lo = np.min(vertices, axis=0) - h
        hi = np.max(vertices, axis=0) + h
        self.shape = tuple(int(k) for k in np.ceil((hi - lo) / h).astype(int))
        self.origin = lo + 0.5 * h  # centre of voxel (0, 0, 0)
        axes = [self.origin[k] + h * np.arange(self.shape[k]) for k in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.inside = ~self.scene.outside(grid).reshape(self.shape)
        self.index = np.flatnonzero(self.inside.ravel())  # node -> linear voxel index
        self.centres = grid[self.index]
        self.r = self.wall_distance(self.centres)

    def wall_distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) distance (mm) from points (n, 3) mm to the nearest wall triangle."""
        if len(points) == 0:
            return np.zeros(0)
        pts = self._o3d.core.Tensor(np.ascontiguousarray(points, np.float32))
        return self.wall.compute_distance(pts).numpy().astype(np.float64)

    def graph(self, power: float = 2.0):
        """Sparse (N, N) 26-neighbour graph of interior voxels, cost = length / (r^p + eps)."""
        from scipy.sparse import coo_matrix

        node = np.full(self.inside.size, -1, np.int64)
        node[self.index] = np.arange(len(self.index))
        node = node.reshape(self.shape)
        rp = self.r**power
        eps = 1e-3 * self.h**power
        rows, cols, cost = [], [], []
        for off in _half_offsets():
            a = node[_slab(off, self.shape, 0)]
            b = node[_slab(off, self.shape, 1)]
            ok = (a >= 0) & (b >= 0)
            a, b = a[ok], b[ok]
            rows.append(a)
            cols.append(b)
            cost.append(self.h * np.linalg.norm(off) / (0.5 * (rp[a] + rp[b]) + eps))
        rows, cols, cost = map(np.concatenate, (rows, cols, cost))
        n = len(self.index)
        return coo_matrix((cost, (rows, cols)), shape=(n, n)).tocsr()

    def nearest_node(self, p: np.ndarray) -> tuple[int, float]:
        """Interior voxel nearest to point p (3,) mm, and its distance (mm)."""
        d = np.linalg.norm(self.centres - p, axis=1)
        i = int(np.argmin(d))
        return i, float(d[i])


def _half_offsets() -> list[np.ndarray]:
    """The 13 neighbour offsets of the 26-neighbourhood with the first nonzero entry > 0."""
    out = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                o = np.array([dx, dy, dz])
                nz = o[o != 0]
                if len(nz) and nz[0] > 0:
                    out.append(o)
    return out


def _slab(off, shape, which: int):
    """Slices selecting voxel a (which=0) or its neighbour a + off (which=1), over all a for
    which both lie in the grid."""
    sl = []
    for o, n in zip(off, shape):
        if o >= 0:
            sl.append(slice(0, n - o) if which == 0 else slice(o, n))
        else:
            sl.append(slice(-o, n) if which == 0 else slice(0, n + o))
    return tuple(sl)


def _voxel_size(vertices, r_ref: float | None) -> float:
    """About 1 mm (a fifth of the narrower main end's radius if smaller), coarsened so the
    bounding-box grid stays under ``_MAX_VOXELS``."""
    h = 1.0 if r_ref is None else float(np.clip(0.2 * r_ref, 0.1, 1.0))
    ext = np.ptp(np.asarray(vertices), axis=0) + 2.0 * h
    return float(max(h, (np.prod(ext) / _MAX_VOXELS) ** (1.0 / 3.0)))


# --------------------------------------------------------------------------- paths
def _chain(pred: np.ndarray, src: int, dst: int) -> np.ndarray:
    """Node path src -> dst from a Dijkstra predecessor array."""
    out = [dst]
    while out[-1] != src:
        out.append(int(pred[out[-1]]))
    return np.asarray(out[::-1], np.int64)


def _branch_openings(lumen: _Lumen, main: np.ndarray, branch_paths: list[np.ndarray]):
    """Arc length (mm, from the main path's start) where each branch path leaves the main lumen.

    A branch path (voxel nodes from the main start to a side-branch end) shares the main path
    up to the junction; it is taken to leave where it first lies farther from the main path
    than the local main radius.
    """
    from scipy.spatial import cKDTree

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
    pad = np.concatenate([2 * p[0] - p[k:0:-1], p, 2 * p[-1] - p[-2:-k - 2:-1]])
    out = gaussian_filter1d(pad, sigma_pts, axis=0, mode="nearest")[k:k + len(p)]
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


def _recentre(lumen: _Lumen, p: np.ndarray, rho: np.ndarray, m: int = 7) -> np.ndarray:
    """Move each interior point of p (n, 3) to the wall-distance maximum over an m x m grid on
    the disc of radius rho (n,) in its normal plane (end points stay)."""
    u, w = _normal_frames(p)
    g = np.linspace(-1.0, 1.0, m)
    a, b = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    disc = a * a + b * b <= 1.0 + 1e-9
    a, b = a[disc], b[disc]
    off = (rho[:, None, None] * (a[None, :, None] * u[:, None, :] + b[None, :, None] * w[:, None, :]))
    cand = p[:, None, :] + off  # (n, k, 3)
    d = lumen.wall_distance(cand.reshape(-1, 3)).reshape(len(p), -1)
    # candidates outside the lumen are not allowed: their wall distance means nothing
    out = lumen.scene.outside(cand.reshape(-1, 3)).reshape(d.shape)
    d[out] = -1.0
    best = cand[np.arange(len(p)), np.argmax(d, axis=1)]
    q = p.copy()
    q[1:-1] = best[1:-1]
    return q


def _refine(lumen: _Lumen, raw: np.ndarray) -> np.ndarray:
    """Smooth and re-centre a voxel path (n, 3) mm; returns a polyline with points ~h apart."""
    h = lumen.h
    p = _smooth(resample_polyline(raw, h), 2.0)  # sigma 2 voxels: removes the staircase
    for frac in (0.3, 0.12, 0.05):  # coarse-to-fine search radius, fraction of the radius
        r = np.maximum(lumen.wall_distance(p), h)
        p = _recentre(lumen, p, np.maximum(frac * r, 0.25 * h))
        p = resample_polyline(_smooth(p, 1.0), h)
    return p


# --------------------------------------------------------------------------- main
def extract_centerline(vertices, faces, *, start=None, end=None, spacing_mm: float = 3.97,
                       name: str = "mesh", caps: Sequence | None = None,
                       voxel_mm: float | None = None) -> CenterlineResult:
    """Centre line of a closed lumen surface, ordered access side -> valve.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Watertight, outward-oriented lumen surface with flat ends (cut faces or planar caps).
    start, end : (3,) float, mm, optional
        Seed points (both or neither): the centre line runs from the lumen point nearest
        ``start`` (access side) to the one nearest ``end`` (valve side).
    spacing_mm : float, mm
        Arc-length spacing of the output points.
    name : str
        Mesh name for messages.
    caps : sequence of objects with ``.centre`` (3,) mm and ``.radius`` mm, optional
        Planar caps added by mesh repair (``.normal`` used when present); they replace the
        automatic flat-end detection as end candidates.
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

    from .penetration import check_watertight

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    check_watertight(v, f, name)  # inside/outside (the voxel lumen) needs a closed surface
    if (start is None) != (end is None):
        raise JaxcathError(f"{name}: give both --start and --end seed points, or neither")
    if not spacing_mm > 0:
        raise JaxcathError(f"{name}: centre-line spacing must be > 0 mm, got {spacing_mm}")
    ends = _ends_from_caps(v, f, caps) if caps is not None else find_vessel_ends(v, f)
    seeded = start is not None
    if not seeded and len(ends) < 2:
        raise JaxcathError(f"{name}: found {len(ends)} flat vessel end(s), need 2 to choose the "
                           "main path; pass --start and --end seed points (mm)")
    cap_faces = np.concatenate([e.face_ids for e in ends] + [np.zeros(0, np.int64)])
    r_ref = None if seeded else min(ends[0].radius, ends[1].radius)
    h = float(voxel_mm) if voxel_mm else _voxel_size(v, r_ref)
    lumen = _Lumen(v, f, cap_faces.astype(np.int64), h)
    if len(lumen.index) < 2:
        raise JaxcathError(f"{name}: no voxels inside the surface at {h:.2g} mm; is the mesh "
                           "closed, outward-oriented and in mm?")
    graph = lumen.graph()

    if seeded:
        pa, pb = (_seed_point(lumen, np.asarray(x, np.float64).reshape(3), name, lbl)
                  for x, lbl in ((start, "start"), (end, "end")))
        a, b = lumen.nearest_node(pa)[0], lumen.nearest_node(pb)[0]
        dist, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
        _check_connected(dist, b, name, pa, pb, h)
        raw = np.vstack([pa, lumen.centres[_chain(pred, a, b)], pb])
        i_acc = i_valve = None
        msg = (f"{name}: centre line from the start seed ({_fmt(pa)}) to the end seed "
               f"({_fmt(pb)}) as given")
    else:
        raw, i_acc, i_valve, msg, width = _main_path(lumen, graph, ends, name)
        ends = [replace(e, lumen_radius=float(w)) for e, w in zip(ends, width)]

    gap = arc_length(raw)[-1]
    if gap < 2 * h:
        raise JaxcathError(f"{name}: the two ends ({_fmt(raw[0])}) and ({_fmt(raw[-1])}) are only "
                           f"{gap:.1f} mm apart through the lumen; pass --start and --end seed "
                           "points at the two ends of the vessel")
    dense = _refine(lumen, raw)
    pts = resample_polyline(dense, spacing_mm)
    rad = lumen.wall_distance(pts)
    bad = lumen.scene.outside(pts)
    if bad.any():
        raise JaxcathError(f"{name}: the centre line leaves the lumen at {bad.sum()} point(s) "
                           f"(first at {_fmt(pts[np.argmax(bad)])}); check the mesh for holes "
                           "or self-intersections, or pass --start and --end seed points")
    msg += f"; {len(pts)} points, {arc_length(pts)[-1]:.0f} mm, voxel {h:.2g} mm"
    return CenterlineResult(points=pts, radius=rad, message=msg, ends=tuple(ends),
                            access_end=i_acc, valve_end=i_valve, voxel_mm=h)


def _fmt(p) -> str:
    return ", ".join(f"{x:.1f}" for x in p)


def _seed_point(lumen: _Lumen, seed: np.ndarray, name: str, label: str) -> np.ndarray:
    """The seed if it lies inside the lumen, else the nearest interior voxel centre (an
    error if that is far: more than 3 voxels or 5 mm)."""
    if not lumen.scene.outside(seed[None])[0]:
        return seed
    i, d = lumen.nearest_node(seed)
    if d > max(5.0, 3 * lumen.h):
        raise JaxcathError(f"{name}: the {label} seed ({_fmt(seed)}) mm is outside the lumen, "
                           f"{d:.0f} mm from it; give a point inside the vessel (mm, the mesh's "
                           "coordinates)")
    return lumen.centres[i]


def _check_connected(dist, b, name, pa, pb, h) -> None:
    if not np.isfinite(dist[b]):
        raise JaxcathError(f"{name}: the ends at ({_fmt(pa)}) and ({_fmt(pb)}) are not connected "
                           f"through the lumen at voxel size {h:.2g} mm; check the mesh for "
                           "pinched or closed-off segments, or pass other seed points")


def _end_point(lumen: _Lumen, e: VesselEnd) -> tuple[np.ndarray, int]:
    """Path end point just inside a vessel end (half a voxel in from its centre), and the
    interior voxel nearest to it."""
    p = e.centre - 0.5 * lumen.h * e.normal
    if lumen.scene.outside(p[None])[0]:
        p = lumen.centres[lumen.nearest_node(p)[0]]
    return p, lumen.nearest_node(p)[0]


def _end_width(lumen: _Lumen, nodes: np.ndarray) -> float:
    """Lumen radius (mm) just inside a vessel end: the median wall distance over 2-12 mm along
    a voxel path (node indices) that starts at the end.

    This, not the cap's equivalent radius, says how wide a vessel is: a cap over an oblique or
    irregular opening (seen on the repaired CathSim phantom: a 24 mm cap on a 5 mm vessel) can
    be far wider than the lumen behind it.
    """
    r = lumen.r[nodes]
    s = arc_length(_smooth(lumen.centres[nodes], 2.0))
    win = (s >= 2.0) & (s <= 12.0)
    return float(np.median(r[win] if win.any() else r))


def _main_path(lumen: _Lumen, graph, ends: list[VesselEnd], name: str):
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
    s_open, length = _branch_openings(lumen, main, [_chain(pred, nodes[a], nodes[k])
                                                    for k in side])
    first, why = _choose_valve(width[a], width[b], s_open, length, len(ends) - 2)
    raw = np.vstack([pts[a], lumen.centres[main], pts[b]])
    valve, acc = (a, b) if first == 0 else (b, a)
    if first == 0:
        raw = raw[::-1]
    msg = (f"{name}: valve end at ({_fmt(ends[valve].centre)}) r={width[valve]:.1f} mm, access "
           f"end at ({_fmt(ends[acc].centre)}) r={width[acc]:.1f} mm (lumen radius near each "
           f"end; the two widest of {len(ends)} ends): {why}")
    return raw, acc, valve, msg, width


def _choose_valve(r0: float, r1: float, s_open: np.ndarray, length: float,
                  n_other: int) -> tuple[int, str]:
    """Which of the two main ends (0 or 1) is the valve, and the reason in words.

    Parameters
    ----------
    r0, r1 : float, mm
        Lumen radius near end 0 and end 1.
    s_open : (k,) float, mm
        Arc lengths (from end 0) of the side-branch openings along the main path.
    length : float, mm
        Main path length.
    n_other : int
        Number of other vessel ends (for the message).
    """
    wider = 0 if r0 >= r1 else 1
    if len(s_open) == 0:
        return wider, (f"no side branch opening on the main path ({n_other} other end(s)), so "
                       "the wider end is taken as the aortic root")
    d0, d1 = float(s_open.min()), float(length - s_open.max())
    near = 0 if d0 < d1 else 1
    ratio = max(d0, d1) / max(min(d0, d1), 1e-9)
    dn, df = (d0, d1) if near == 0 else (d1, d0)
    tail = f"{len(s_open)} side branch(es) on the {length:.0f} mm main path"
    if ratio >= _RATIO_CLEAR:
        return near, (f"{dn:.0f} mm along the path to the first side branch vs {df:.0f} mm from "
                      f"the other end ({tail}; the ascending aorta is the short branch-free end)")
    if abs(r0 - r1) > 0.05 * max(r0, r1):
        return wider, (f"side branches {dn:.0f} vs {df:.0f} mm from the two ends are too close to "
                       f"tell ({tail}), so the wider end is taken as the aortic root")
    return near, (f"ambiguous: side branches {dn:.0f} vs {df:.0f} mm from ends of equal width "
                  f"({tail}); the nearer one is taken; pass --start and --end seed points to be "
                  "sure")
