"""Repair and validation of an aorta lumen surface, so that inside/outside is defined.

A segmented aorta (CT -> marching cubes -> STL) usually arrives as an unmerged triangle soup,
open at every vessel end (descending/abdominal end, root, supra-aortic branches), sometimes with
flipped or duplicated triangles, floating specks, and the whole surface inside out.
:func:`repair_mesh` turns it into a closed, consistently wound surface with outward normals, in
these steps:

1. merge duplicate vertices (tolerance 1e-6 x the bounding-box diagonal);
2. drop degenerate faces (a repeated corner, or zero area) and duplicate faces (same corners);
3. drop unreferenced vertices;
4. resolve non-manifold edges (three or more faces on one edge): the surface is split into
   manifold sheets and the sheets are kept largest first while no edge gets a third face;
5. keep the largest connected piece;
6. make the winding consistent (a breadth-first walk over the faces, flipping neighbours whose
   shared edge runs the same way);
7. cap every open boundary loop with a planar cap (a fan from the loop centre when the loop is
   star-shaped around it, else ear clipping), recording a :class:`Cap` per loop;
8. turn the normals outward (positive enclosed volume);
9. if the closed surface is a thick-walled vessel model (an inner lumen wall and an outer wall
   joined by rims at the open ends, as 3-D printed phantoms are, e.g. CathSim's
   ``low_tort.stl``), keep only the lumen wall and cap it again (see :func:`_lumen_of_wall`);
10. check that every edge is shared by exactly two consistently wound faces.

:func:`load_mesh` is the whole chain used for ``aorta.mesh=FILE``: read, validate, detect the
units, repair.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import JaxcathError
from .mesh_io import detect_units, read_mesh

__all__ = ["Cap", "RepairReport", "MIN_FACES", "validate_mesh", "repair_mesh", "load_mesh"]

MIN_FACES = 100  # fewer faces cannot describe an aorta with its branches

# Merge tolerance, relative to the bounding-box diagonal: far below any real edge (a 200 mm
# aorta at 1e-6 is 0.2 um) but above float32 round-off of STL coordinates.
_MERGE_REL = 1e-6
# A face whose area is below (this x diagonal)^2 has no geometric meaning (numerical zero).
_AREA_REL = 1e-9
# Thick-wall test: rays per face, and the share of the area that must look like a lumen wall.
_WALL_RAYS = 32
_WALL_SHARE = (0.2, 0.8)


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Cap:
    """A planar cap closing one open vessel end.

    Attributes
    ----------
    centre : (3,) float64, mm
        Centre of the cap (its fan vertex, or the area centroid of an ear-clipped cap).
    normal : (3,) float64
        Unit normal, pointing out of the closed surface.
    radius : float, mm
        Equivalent radius ``sqrt(area / pi)``.
    n_boundary : int
        Number of vertices in the boundary loop it closes.
    """

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    n_boundary: int


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_mesh` changed (all counts are of the input after vertex merging).

    Attributes
    ----------
    merged_vertices : int
        Vertices merged into a coincident one.
    degenerate_faces, duplicate_faces : int
        Faces dropped (repeated corner or zero area; same corner set as an earlier face).
    flipped_faces : int
        Faces whose winding disagreed with the rest of the surface and was reversed.
    inverted : bool
        The surface as a whole faced inward and was turned inside out.
    unreferenced_vertices : int
        Vertices used by no face, dropped.
    small_components_removed : int
        Disconnected pieces dropped (all but the largest).
    caps : tuple of Cap
        One per capped boundary loop.
    nonmanifold_faces_removed : int
        Faces dropped to leave at most two faces on every edge.
    wall_faces_removed : int
        Outer-wall and rim faces dropped when a thick-walled vessel model was reduced to its
        lumen (0 if the input was already a lumen surface).
    """

    merged_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    flipped_faces: int = 0
    inverted: bool = False
    unreferenced_vertices: int = 0
    small_components_removed: int = 0
    caps: tuple = field(default_factory=tuple)
    nonmanifold_faces_removed: int = 0
    wall_faces_removed: int = 0

    def summary(self) -> str:
        """One line, e.g. ``"merged 12 duplicate vertices, dropped 3 degenerate faces, capped 5
        open ends (radius 4.1-12.3 mm)"``, or ``"no repair needed"``."""
        parts = []
        n = self.merged_vertices
        if n:
            parts.append(f"merged {n} duplicate vertices")
        if self.degenerate_faces:
            parts.append(f"dropped {self.degenerate_faces} degenerate faces")
        if self.duplicate_faces:
            parts.append(f"dropped {self.duplicate_faces} duplicate faces")
        if self.nonmanifold_faces_removed:
            parts.append(f"dropped {self.nonmanifold_faces_removed} faces at non-manifold edges")
        if self.small_components_removed:
            parts.append(f"removed {self.small_components_removed} small disconnected pieces")
        if self.unreferenced_vertices:
            parts.append(f"removed {self.unreferenced_vertices} unreferenced vertices")
        if self.wall_faces_removed:
            parts.append(f"kept the lumen of a thick-walled model (dropped "
                         f"{self.wall_faces_removed} outer-wall faces)")
        if self.flipped_faces:
            parts.append(f"fixed the winding of {self.flipped_faces} faces")
        if self.inverted and not self.wall_faces_removed:  # a lumen wall always faces inward
            parts.append("turned the surface inside out (normals now outward)")
        if self.caps:
            r = [c.radius for c in self.caps]
            lo, hi = f"{min(r):.1f}", f"{max(r):.1f}"
            rad = lo if lo == hi else f"{lo}-{hi}"
            parts.append(f"capped {len(self.caps)} open end{'s' if len(r) > 1 else ''} "
                         f"(radius {rad} mm)")
        return ", ".join(parts) or "no repair needed"


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------

def validate_mesh(vertices, faces, name: str = "mesh") -> None:
    """Reject inputs that no repair can turn into an aorta surface.

    Parameters
    ----------
    vertices : (V, 3) float, any units
    faces : (F, 3) int
    name : str
        File name for the messages.

    Raises
    ------
    JaxcathError
        No faces (a point cloud), face indices out of range, NaN/inf coordinates, or fewer
        than :data:`MIN_FACES` faces.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise JaxcathError(f"{name}: vertices have shape {v.shape}, expected (V, 3); export the "
                           "mesh again")
    if f.size == 0:
        raise JaxcathError(f"{name}: has no faces, only {len(v)} points (a point cloud); export "
                           "the lumen as a triangle surface mesh")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise JaxcathError(f"{name}: faces have shape {f.shape} and type {f.dtype}, expected "
                           "(F, 3) integers; export the mesh again")
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= len(v):
        raise JaxcathError(f"{name}: face indices out of range (they run {lo}..{hi} but there are "
                           f"{len(v)} vertices); the file is damaged, export it again")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise JaxcathError(f"{name}: {int(bad.sum())} of {len(v)} vertices have NaN or infinite "
                           "coordinates; fix the mesh or export it again")
    if len(f) < MIN_FACES:
        raise JaxcathError(f"{name}: only {len(f)} faces; an aorta surface needs at least "
                           f"{MIN_FACES}, export a finer mesh")


# --------------------------------------------------------------------------------------------
# edge bookkeeping
# --------------------------------------------------------------------------------------------

@dataclass
class _Edges:
    """Undirected edges of a triangle list; half-edge ``3 i + j`` runs f[i, j] -> f[i, j+1]."""

    eid: np.ndarray    # (3F,) edge id of each half-edge
    count: np.ndarray  # (E,) number of half-edges (faces) on each edge
    fwd: np.ndarray    # (3F,) half-edge runs from the lower to the higher vertex index
    order: np.ndarray  # (3F,) half-edges sorted by edge id
    start: np.ndarray  # (E,) first position of each edge in ``order``

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The two half-edges (h1, h2) of every edge shared by exactly two faces."""
        two = np.flatnonzero(self.count == 2)
        s = self.start[two]
        return self.order[s], self.order[s + 1]


def _edges(faces: np.ndarray, n_vertices: int) -> _Edges:
    """Edge table of faces (F, 3) int64 over ``n_vertices`` vertices."""
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    _, eid, count = np.unique(lo * np.int64(n_vertices) + hi, return_inverse=True,
                              return_counts=True)
    eid = eid.ravel()
    order = np.argsort(eid, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    return _Edges(eid, count, a < b, order, start)


def _diag(v: np.ndarray) -> float:
    """Bounding-box diagonal of vertices (V, 3)."""
    return float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0


# --------------------------------------------------------------------------------------------
# steps 1-5: clean-up
# --------------------------------------------------------------------------------------------

def _merge_vertices(v: np.ndarray, f: np.ndarray, tol: float):
    """Merge vertices closer than ``tol`` (mm); the rest keep their order.

    Returns
    -------
    vertices : (V', 3) float64
        The first vertex (in input order) of each group of coincident ones.
    faces : (F, 3) int64
    merged : int
        V - V'.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    # Exact duplicates first (cheap, and most STL soups have only those); + 0.0 makes -0.0
    # and 0.0 the same bytes.
    vc = np.ascontiguousarray(np.asarray(v, np.float64) + 0.0)
    _, first, inv = np.unique(vc.view(np.dtype((np.void, 24))).ravel(), return_index=True,
                              return_inverse=True)
    inv = inv.ravel()
    u = vc[first]
    label = np.arange(len(u))
    if tol > 0 and len(u) > 1:
        pairs = cKDTree(u).query_pairs(tol, output_type="ndarray")
        if len(pairs):
            g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(u),) * 2)
            _, label = connected_components(g, directed=False)
    group = label[inv]                      # group of every input vertex
    n_new = int(group.max()) + 1 if len(group) else 0
    lead = np.full(n_new, len(v), np.int64)
    np.minimum.at(lead, group, np.arange(len(v)))  # first input vertex of each group
    order = np.argsort(lead, kind="stable")
    rank = np.empty(n_new, np.int64)
    rank[order] = np.arange(n_new)
    return vc[lead[order]], rank[group][f], len(v) - n_new


def _drop_degenerate(v: np.ndarray, f: np.ndarray, area_tol: float):
    """Drop faces with a repeated corner or area <= ``area_tol`` (mm^2)."""
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    t = v[f]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    keep = ~rep & (area > area_tol)
    return f[keep], int((~keep).sum())


def _drop_duplicates(f: np.ndarray):
    """Drop faces with the same corner set as an earlier face (either winding)."""
    s = np.ascontiguousarray(np.sort(f, axis=1))
    _, first = np.unique(s.view(np.dtype((np.void, 24))).ravel(), return_index=True)
    keep = np.sort(first)
    return f[keep], len(f) - len(keep)


def _drop_unreferenced(v: np.ndarray, f: np.ndarray):
    """Drop vertices no face uses. Returns (vertices, faces, number dropped)."""
    used = np.zeros(len(v), bool)
    used[f] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[f], int((~used).sum())


def _face_components(f: np.ndarray, n_vertices: int) -> np.ndarray:
    """(F,) label of the vertex-connected piece each face belongs to."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = f.ravel()
    b = f[:, [1, 2, 0]].ravel()
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_vertices, n_vertices))
    _, lab = connected_components(g, directed=False)
    return lab[f[:, 0]]


def _keep_largest(f: np.ndarray, n_vertices: int):
    """Keep the faces of the largest vertex-connected piece. Returns (faces, pieces dropped)."""
    lab = _face_components(f, n_vertices)
    sizes = np.bincount(lab)
    n_pieces = int((sizes > 0).sum())
    return f[lab == np.argmax(sizes)], n_pieces - 1


def _resolve_nonmanifold(f: np.ndarray, n_vertices: int):
    """Drop faces until no edge has more than two.

    The faces are grouped into sheets connected through two-face edges; sheets are accepted
    largest first unless they would put a third face on an edge. For a surface with a
    double-sided fin or a flange glued on along an edge, this keeps the big surface and the
    pieces that continue it, and drops the fin.

    Returns
    -------
    faces : (F', 3) int64
    dropped : int
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = _edges(f, n_vertices)
    if len(e.count) == 0 or e.count.max() <= 2:
        return f, 0
    h1, h2 = e.pairs()
    F = len(f)
    g = coo_matrix((np.ones(len(h1)), (h1 // 3, h2 // 3)), shape=(F, F))
    n_sheets, sheet = connected_components(g, directed=False)
    face_of = np.arange(3 * F) // 3
    by_sheet = np.argsort(sheet[face_of], kind="stable")  # half-edges grouped by sheet
    bounds = np.concatenate([[0], np.cumsum(np.bincount(sheet[face_of], minlength=n_sheets))])
    use = np.zeros(len(e.count), np.int64)
    keep = np.zeros(n_sheets, bool)
    for k, s in enumerate(np.argsort(-np.bincount(sheet, minlength=n_sheets), kind="stable")):
        ids, c = np.unique(e.eid[by_sheet[bounds[s]:bounds[s + 1]]], return_counts=True)
        if k == 0 or np.all(use[ids] + c <= 2):
            use[ids] += c
            keep[s] = True
    mask = keep[sheet]
    return f[mask], int((~mask).sum())


# --------------------------------------------------------------------------------------------
# step 6: consistent winding
# --------------------------------------------------------------------------------------------

def _orient(f: np.ndarray, n_vertices: int, name: str):
    """Make the winding consistent across every two-face edge.

    A breadth-first tree over the face adjacency (one tree per edge-connected piece, hung
    under a virtual root) fixes each face's flip relative to its parent; the flips are then
    accumulated to the root by pointer jumping (log-depth numpy steps, no Python loop over
    faces).

    Returns
    -------
    faces : (F, 3) int64, rewound
    flip : (F,) bool
        Faces that were reversed.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    F = len(f)
    e = _edges(f, n_vertices)
    h1, h2 = e.pairs()
    a, b = h1 // 3, h2 // 3
    rel = e.fwd[h1] == e.fwd[h2]  # True: the two faces disagree, exactly one must flip
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(F, F)).tocsr()
    _, comp = connected_components(g, directed=False)
    _, roots = np.unique(comp, return_index=True)
    root = F  # virtual root joined to one face of every piece
    rows = np.concatenate([a, b, np.full(len(roots), root)])
    cols = np.concatenate([b, a, roots])
    tree_g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(F + 1, F + 1)).tocsr()
    _, pred = breadth_first_order(tree_g, root, directed=True, return_predecessors=True)
    pred = pred.astype(np.int64)
    pred[root] = root
    # Relation of each face to its tree parent, looked up by a sorted pair key.
    key = np.minimum(a, b) * (F + 1) + np.maximum(a, b)
    srt = np.argsort(key)
    child = np.arange(F)
    par = pred[:F]
    q = np.minimum(child, par) * (F + 1) + np.maximum(child, par)
    pos = np.clip(np.searchsorted(key[srt], q), 0, max(len(key) - 1, 0))
    parity = np.zeros(F + 1, bool)
    if len(key):
        parity[:F] = np.where(par == root, False, rel[srt][pos])
    anc = pred.copy()
    while np.any(anc != root):
        parity = parity ^ parity[anc]
        anc = anc[anc]
    flip = parity[:F]
    f = np.where(flip[:, None], f[:, ::-1], f)
    fwd = e.fwd ^ np.repeat(flip, 3)
    # Reversing a face keeps its edges but reverses their direction (half-edge ids move,
    # the undirected edges do not), so the edge table stays valid.
    bad = int(np.sum(fwd[h1] == fwd[h2]))
    if bad:
        raise JaxcathError(f"{name}: the surface is non-orientable ({bad} edges cannot be wound "
                           "consistently, e.g. a Moebius-like fold); repair the segmentation in "
                           "a mesh editor")
    return f, flip


# --------------------------------------------------------------------------------------------
# step 7: caps
# --------------------------------------------------------------------------------------------

def _boundary_loops(f: np.ndarray, n_vertices: int) -> list[list[int]]:
    """Simple boundary loops of a consistently wound surface.

    Each loop lists vertices in the direction of its boundary half-edges. Where two loops
    touch at a vertex (a pinch), the closed walk through it is split there into simple loops.
    """
    e = _edges(f, n_vertices)
    hb = np.flatnonzero(e.count[e.eid] == 1)
    if len(hb) == 0:
        return []
    src = f.ravel()[hb].tolist()
    dst = f[:, [1, 2, 0]].ravel()[hb].tolist()
    out: dict[int, list[int]] = defaultdict(list)
    for s, t in zip(src, dst):
        out[s].append(t)
    loops = []
    while out:
        start = next(iter(out))
        walk, cur = [start], start
        while True:
            nxt_list = out.get(cur)
            if not nxt_list:
                raise ValueError(f"boundary walk stuck at vertex {cur}")
            nxt = nxt_list.pop()
            if not nxt_list:
                del out[cur]
            if nxt == start and start not in out:
                break
            walk.append(nxt)
            cur = nxt
        loops += _split_simple(walk)
    return loops


def _split_simple(walk: list[int]) -> list[list[int]]:
    """Split a closed walk (last vertex joins the first) into simple loops at repeats."""
    loops, stack, pos = [], [], {}
    for vtx in walk + [walk[0]]:
        if vtx in pos:
            i = pos[vtx]
            loop = stack[i:]
            for u in loop[1:]:
                del pos[u]
            del stack[i + 1:]
            if len(loop) >= 3:
                loops.append(loop)
        else:
            pos[vtx] = len(stack)
            stack.append(vtx)
    return loops


def _plane_coords(p: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(n, 2) coordinates of points (n, 3) in their best-fit plane through ``centre``."""
    _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
    return (p - centre) @ vt[:2].T


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _ear_clip(q: np.ndarray) -> list[tuple[int, int, int]] | None:
    """Triangles (index triples, counter-clockwise) of a counter-clockwise simple polygon
    (n, 2), or None if no ear is found (a self-intersecting outline)."""
    idx = list(range(len(q)))
    tris = []
    scale = float(np.abs(q).max()) ** 2 or 1.0
    while len(idx) > 3:
        m = len(idx)
        pts = q[idx]
        for t in range(m):
            i0, i1, i2 = (t - 1) % m, t, (t + 1) % m
            a, b, c = pts[i0], pts[i1], pts[i2]
            if _cross2(b - a, c - b) <= 1e-12 * scale:
                continue  # reflex or flat corner
            others = np.delete(pts, [i0, i1, i2], axis=0)
            inside = ((_cross2(b - a, others - a) >= 0) & (_cross2(c - b, others - b) >= 0)
                      & (_cross2(a - c, others - c) >= 0))
            if not inside.any():
                tris.append((idx[i0], idx[i1], idx[i2]))
                del idx[i1]
                break
        else:
            return None
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def _cap_loops(v: np.ndarray, f: np.ndarray, name: str):
    """Close every boundary loop with a planar cap.

    Returns
    -------
    vertices : (V + n_fan, 3) float64
        Input vertices, then one centre vertex per fan cap.
    faces : (F + n_cap_faces, 3) int64
        Input faces, then the cap faces, loop after loop.
    caps : list of (first_face, end_face, centre_vertex or -1, n_boundary)
    """
    try:
        loops = _boundary_loops(f, len(v))
    except ValueError as exc:
        raise JaxcathError(f"{name}: cannot trace the open boundary ({exc}); repair the "
                           "segmentation in a mesh editor") from None
    new_v, new_f, caps = [v], [f], []
    n_v, n_f = len(v), len(f)
    # Existing edges: an ear-clipping diagonal must not be one of them (it would get a third
    # face), whereas fan edges all end at a new vertex.
    a_, b_ = f.ravel(), f[:, [1, 2, 0]].ravel()
    known = np.unique(np.minimum(a_, b_) * np.int64(len(v)) + np.maximum(a_, b_))
    for loop in loops:
        # The cap runs each boundary edge the other way, so it walks the loop reversed.
        ring = np.array(loop[::-1], np.int64)
        p = v[ring]
        seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
        w = seg + np.roll(seg, 1)
        centre = (p * w[:, None]).sum(0) / w.sum() if w.sum() > 0 else p.mean(0)
        if len(ring) == 3:
            tri, cidx = ring[None, :], -1
        else:
            q = _plane_coords(p, centre)
            area = 0.5 * _cross2(q, np.roll(q, -1, axis=0)).sum()
            if area < 0:
                q = q * np.array([1.0, -1.0])  # mirror so the outline is counter-clockwise
            fan_ok = np.all(_cross2(q, np.roll(q, -1, axis=0)) > 0)
            ears = None if fan_ok or len(ring) > 1000 else _ear_clip(q)
            if ears is not None and _has_known_edge(ring[np.array(ears)], known, len(v)):
                ears = None
            if ears is not None:
                tri, cidx = ring[np.array(ears)], -1
            else:
                # A fan from the centre: exact for star-shaped loops, and still a closed
                # (if folded) cap for the rare loop that is neither star-shaped nor simple.
                cidx = n_v
                new_v.append(centre[None, :])
                n_v += 1
                tri = np.column_stack([np.full(len(ring), cidx), ring, np.roll(ring, -1)])
        new_f.append(tri)
        caps.append((n_f, n_f + len(tri), cidx, len(ring)))
        n_f += len(tri)
    return np.concatenate(new_v), np.concatenate(new_f).astype(np.int64), caps


def _has_known_edge(tri: np.ndarray, known: np.ndarray, n_vertices: int) -> bool:
    """True if a cap triangle (k, 3) uses a diagonal that is already an edge of the surface."""
    a, b = tri.ravel(), tri[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * np.int64(n_vertices) + np.maximum(a, b)
    pos = np.clip(np.searchsorted(known, key), 0, len(known) - 1)
    hits = known[pos] == key
    # The loop's own edges are known edges too (each used once by the cap): allow exactly those.
    return int(hits.sum()) > len(tri) + 2


def _cap_records(v: np.ndarray, f: np.ndarray, caps) -> tuple[Cap, ...]:
    """:class:`Cap` of each (first_face, end_face, centre_vertex, n) range of final faces."""
    out = []
    for a, b, cidx, n in caps:
        t = v[f[a:b]]
        cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        areas = 0.5 * np.linalg.norm(cr, axis=1)
        area = float(areas.sum())
        nv = cr.sum(axis=0)
        normal = nv / (np.linalg.norm(nv) or 1.0)
        centre = v[cidx] if cidx >= 0 else (t.mean(axis=1) * areas[:, None]).sum(0) / (area or 1.0)
        out.append(Cap(np.array(centre, np.float64), np.array(normal, np.float64),
                       float(np.sqrt(area / np.pi)), int(n)))
    return tuple(out)


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Enclosed volume (mm^3) of a closed surface; positive when normals point outward."""
    t = v[f] - v.mean(axis=0)  # about the centroid, to keep round-off small
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


# --------------------------------------------------------------------------------------------
# step 9: thick-walled vessel models
# --------------------------------------------------------------------------------------------

def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _ray_scene(v: np.ndarray, f: np.ndarray):
    """Open3D ray-casting scene of a triangle surface."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
    return scene


def _cast(scene, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(n,) hit distance (inf for a miss) of rays (n, 3) + (n, 3)."""
    import open3d as o3d

    rays = np.concatenate([origins, dirs], axis=-1).reshape(-1, 6).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)


def _face_frames(v: np.ndarray, f: np.ndarray):
    """Per-face ray origins just off the outward side (F, 3), unit normals (F, 3), offset."""
    t = v[f]
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    eps = 1e-3 * float(np.linalg.norm(t[:, 1] - t[:, 0], axis=1).mean())
    return t.mean(axis=1), nrm, eps


def _escape_fraction(scene, centre: np.ndarray, nrm: np.ndarray, eps: float,
                     n_rays: int = _WALL_RAYS) -> np.ndarray:
    """(F,) share of rays from each face that leave the model.

    Rays start just off the face, on its outward side, spread over the hemisphere around its
    normal. From the outer wall of a vessel most rays escape; from the lumen wall (whose
    outward side faces into the lumen) almost none do.
    """
    d = _fibonacci_sphere(n_rays)
    out = np.empty(len(centre))
    chunk = max(1, 400_000 // n_rays)
    for s in range(0, len(centre), chunk):
        nn = nrm[s:s + chunk]
        dirs = d[None] * np.sign(nn @ d.T)[:, :, None]  # mirror into the outward hemisphere
        o = np.broadcast_to((centre[s:s + chunk] + eps * nn)[:, None], dirs.shape)
        hit = _cast(scene, o, dirs).reshape(len(nn), n_rays)
        out[s:s + chunk] = np.isinf(hit).mean(axis=1)
    return out


def _nested_caps(v: np.ndarray, f: np.ndarray, caps) -> bool:
    """True if two caps lie in one plane, one inside the other: the inner and outer wall of a
    thick-walled model left open at the same end (like the inlet of CathSim's phantom)."""
    recs = _cap_records(v, f, caps)
    for i, a in enumerate(recs):
        for b in recs[i + 1:]:
            if abs(float(a.normal @ b.normal)) < 0.95:
                continue
            gap = b.centre - a.centre
            big = max(a.radius, b.radius)
            if abs(float(gap @ a.normal)) < 0.2 * big and np.linalg.norm(gap) < 0.5 * big:
                return True
    return False


def _face_graph(f: np.ndarray, n_vertices: int):
    """Symmetric (F, F) sparse adjacency of faces sharing a two-face edge."""
    from scipy.sparse import coo_matrix

    h1, h2 = _edges(f, n_vertices).pairs()
    a, b = h1 // 3, h2 // 3
    F = len(f)
    return coo_matrix((np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))),
                      shape=(F, F)).tocsr()


def _split_by_score(g, score: np.ndarray, area: np.ndarray, threshold: float) -> np.ndarray:
    """(F,) bool lumen mask: faces scoring below ``threshold``, cleaned to one piece.

    The largest connected piece of the low-score faces is kept; every piece of the other
    label except its largest (the outer wall with its rims) is an island inside the lumen
    and joins it.
    """
    from scipy.sparse.csgraph import connected_components

    inner = score < threshold
    for label in (True, False):
        sel = np.flatnonzero(inner == label)
        if len(sel) == 0:
            continue
        _, lab = connected_components(g[sel][:, sel], directed=False)
        big = lab == np.argmax(np.bincount(lab, weights=area[sel]))
        inner[sel[~big]] = not label
    return inner


def _euler_capped(f: np.ndarray, n_vertices: int) -> int:
    """Euler characteristic of a surface (F, 3) once each boundary loop is capped."""
    n_edges = len(_edges(f, n_vertices).count)
    return len(np.unique(f)) - n_edges + len(f) + len(_boundary_loops(f, n_vertices))


def _lumen_of_wall(v: np.ndarray, f: np.ndarray, n_faces: int, caps) -> np.ndarray | None:
    """Faces of the lumen wall if the closed surface is a thick-walled vessel model, else None.

    A lumen surface capped at its ends is a topological sphere (Euler characteristic 2). A
    vessel modelled with its wall (inner surface, outer surface, and rims joining them at each
    open end, as in 3-D printed phantoms) is a sphere with a handle per extra end, so its
    Euler characteristic is below 2; an end left open without a rim shows as two nested caps
    in one plane. Only then is the model examined further: rays cast off each face
    (:func:`_escape_fraction`) hardly ever escape from the lumen wall and mostly escape from
    the outer wall. It is taken for a wall model if 20-80 % of the area looks like lumen
    wall, and that wall is thin: along the inward normal the material is under 0.3 times as
    thick as the lumen is wide along the outward normal (a torus, say, has Euler
    characteristic 0 but is a solid lumen, not a wall). The split is made at an escape share
    of 0.6 (0.5 or 0.7 if that does not give a lumen that caps to a sphere), without
    smoothing the scores: averaging blurs the sharp rims and, at a self-intersecting branch
    junction, turned a crease into a long slit.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        Closed, outward surface; its first ``n_faces`` faces are the input's, the rest caps.
    caps : list
        The cap ranges of :func:`_cap_loops`.

    Returns
    -------
    mask : (n_faces,) bool or None
    """
    n_edges = len(_edges(f, len(v)).count)
    if len(np.unique(f)) - n_edges + len(f) >= 2 and not _nested_caps(v, f, caps):
        return None
    scene = _ray_scene(v, f)
    centre, nrm, eps = _face_frames(v, f[:n_faces])
    score = _escape_fraction(scene, centre, nrm, eps)
    t = v[f[:n_faces]]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    cand = score < 0.5
    share = area[cand].sum() / area.sum()
    if not _WALL_SHARE[0] <= share <= _WALL_SHARE[1]:
        return None
    across = _cast(scene, centre[cand] + eps * nrm[cand], nrm[cand])     # the lumen
    through = _cast(scene, centre[cand] - eps * nrm[cand], -nrm[cand])   # the wall
    across, through = across[np.isfinite(across)], through[np.isfinite(through)]
    if not len(across) or not len(through) or np.median(through) > 0.3 * np.median(across):
        return None
    g = _face_graph(f[:n_faces], len(v))
    first = None
    for threshold in (0.6, 0.5, 0.7):
        inner = _split_by_score(g, score, area, threshold)
        if _euler_capped(f[:n_faces][inner], len(v)) == 2:
            return inner
        first = inner if first is None else first
    return first


# --------------------------------------------------------------------------------------------
# steps 8 and 10: orientation and the final check
# --------------------------------------------------------------------------------------------

def _check_closed(v: np.ndarray, f: np.ndarray, name: str) -> None:
    """Raise unless every edge has exactly two faces that run it in opposite directions."""
    e = _edges(f, len(v))
    nm = int((e.count > 2).sum())
    if nm:
        raise JaxcathError(f"{name}: non-manifold edges remain ({nm}, three or more faces on one "
                           "edge); repair the segmentation in a mesh editor")
    n_open = int((e.count == 1).sum())
    if n_open:
        raise JaxcathError(f"{name}: open edges remain after capping ({n_open}); repair the "
                           "segmentation in a mesh editor")
    h1, h2 = e.pairs()
    bad = int(np.sum(e.fwd[h1] == e.fwd[h2]))
    if bad:
        raise JaxcathError(f"{name}: inconsistent winding remains on {bad} edges; repair the "
                           "segmentation in a mesh editor")


def _close(v: np.ndarray, f: np.ndarray, name: str):
    """Cap the loops of a consistently wound surface and turn it outward.

    Returns (vertices, faces, caps, inverted) with the input faces first.
    """
    v, f, caps = _cap_loops(v, f, name)
    inverted = _signed_volume(v, f) < 0
    if inverted:
        f = f[:, ::-1].copy()
    return v, f, caps, inverted


def repair_mesh(vertices, faces, name: str = "mesh"):
    """Turn a segmented aorta surface into a closed, outward, consistently wound surface.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Any triangle surface that passed :func:`validate_mesh`: a soup, open vessel ends,
        flipped faces, specks, inside out, or a thick-walled vessel model.
    name : str
        File name for the messages.

    Returns
    -------
    vertices : (V', 3) float64, mm
    faces : (F', 3) int64
        Watertight: every edge shared by exactly two faces, wound consistently, normals
        outward (positive volume). The input's faces come first, then the caps.
    report : RepairReport

    Raises
    ------
    JaxcathError
        The surface cannot be closed (non-manifold or open edges remain, non-orientable).
    """
    from .penetration import check_watertight

    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    diag = _diag(v)
    v, f, merged = _merge_vertices(v, f, _MERGE_REL * diag)
    f, n_deg = _drop_degenerate(v, f, (_AREA_REL * diag) ** 2)
    f, n_dup = _drop_duplicates(f)
    v, f, n_unref = _drop_unreferenced(v, f)
    if len(f) == 0:
        raise JaxcathError(f"{name}: no faces are left after dropping degenerate ones; export "
                           "the mesh again")
    f, n_nm = _resolve_nonmanifold(f, len(v))
    f, n_small = _keep_largest(f, len(v))
    v, f, _ = _drop_unreferenced(v, f)
    f, flip = _orient(f, len(v), name)
    n_in = len(f)
    v_c, f_c, caps, inverted = _close(v, f, name)
    flip = flip ^ inverted
    n_wall = 0
    lumen = _lumen_of_wall(v_c, f_c, n_in, caps)
    if lumen is not None:
        # The lumen wall's outward side faces into the lumen: reverse it, drop the rest.
        f = f_c[:n_in][lumen][:, ::-1]
        flip = ~flip[lumen]
        n_wall = int((~lumen).sum())
        v, f, _ = _drop_unreferenced(v_c, f)
        n_in = len(f)
        v_c, f_c, caps, again = _close(v, f, name)
        flip = flip ^ again
    _check_closed(v_c, f_c, name)
    check_watertight(v_c, f_c, name)
    n_flip = int(flip.sum())
    whole = n_flip > n_in / 2  # most faces reversed: the surface as a whole faced inward
    report = RepairReport(
        merged_vertices=merged, degenerate_faces=n_deg, duplicate_faces=n_dup,
        flipped_faces=n_in - n_flip if whole else n_flip, inverted=bool(whole),
        unreferenced_vertices=n_unref, small_components_removed=n_small,
        caps=_cap_records(v_c, f_c, caps), nonmanifold_faces_removed=n_nm,
        wall_faces_removed=n_wall)
    return v_c, f_c, report


def load_mesh(path, units: str = "auto"):
    """Read, validate, scale to mm and repair an aorta surface (what ``aorta.mesh=FILE`` uses).

    Parameters
    ----------
    path : str or Path
        Any format :func:`jaxcath.mesh_io.read_mesh` reads.
    units : {"auto", "mm", "m"}
        See :func:`jaxcath.mesh_io.detect_units`.

    Returns
    -------
    vertices : (V, 3) float64, mm
    faces : (F, 3) int64
        Closed and outward (passes :func:`jaxcath.penetration.check_watertight`).
    report : RepairReport
    units_message : str
        One line saying which units were taken and why.

    Raises
    ------
    JaxcathError
        With a one-line message naming the file, for every unreadable or unusable input.
    """
    path = Path(path)
    name = path.name or str(path)
    v, f = read_mesh(path)
    validate_mesh(v, f, name)
    scale, _, message = detect_units(v, units, name)
    v, f, report = repair_mesh(v * scale, f, name)
    return v, f, report, message
