"""Closing the open ends of a surface: boundary loops, planar caps, and their :class:`Cap` records.

Step 7 of :func:`jaxcath.meshes.repair.repair_mesh`: every open boundary loop of a consistently
wound surface gets a planar cap, a fan from the loop centre when the loop is star-shaped around
it, else an ear clipping in the loop's best-fit plane (a fan again if that fails or would reuse
an existing edge). The cap faces follow the input faces, loop after loop, which
:mod:`jaxcath.anatomy.vessel_ends` relies on to find them again. Host-side numpy.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ..errors import JaxcathError
from .geometry import signed_volume
from .topology import edge_keys, edge_table

__all__ = ["Cap", "boundary_loops", "cap_loops", "cap_records", "close_surface"]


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


def boundary_loops(f: np.ndarray, n_vertices: int) -> list[list[int]]:
    """Simple boundary loops of a consistently wound surface (faces (F, 3) int64).

    Each loop lists vertices in the direction of its boundary half-edges. Where two loops
    touch at a vertex (a pinch), the closed walk through it is split there into simple loops.
    """
    e = edge_table(f, n_vertices)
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
            del stack[i + 1 :]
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
            inside = (
                (_cross2(b - a, others - a) >= 0)
                & (_cross2(c - b, others - b) >= 0)
                & (_cross2(a - c, others - c) >= 0)
            )
            if not inside.any():
                tris.append((idx[i0], idx[i1], idx[i2]))
                del idx[i1]
                break
        else:
            return None
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def cap_loops(v: np.ndarray, f: np.ndarray, name: str):
    """Close every boundary loop with a planar cap.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        Consistently wound surface.
    name : str
        File name for the messages.

    Returns
    -------
    vertices : (V + n_fan, 3) float64
        Input vertices, then one centre vertex per fan cap.
    faces : (F + n_cap_faces, 3) int64
        Input faces, then the cap faces, loop after loop.
    caps : list of (first_face, end_face, centre_vertex or -1, n_boundary)
        One range of cap faces per loop.

    Raises
    ------
    JaxcathError
        The boundary cannot be traced into loops.
    """
    try:
        loops = boundary_loops(f, len(v))
    except ValueError as exc:
        raise JaxcathError(
            f"{name}: cannot trace the open boundary ({exc}); repair the segmentation in a mesh editor"
        ) from None
    new_v, new_f, caps = [v], [f], []
    n_v, n_f = len(v), len(f)
    # Existing edges: an ear-clipping diagonal must not be one of them (it would get a third
    # face), whereas fan edges all end at a new vertex.
    known = None  # sorted, made when the first ear clipping needs it (a fan needs none)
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
            if ears is not None:
                known = _sorted_keys(f, len(v)) if known is None else known
                if _has_known_edge(ring[np.array(ears)], known, len(v)):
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


def _sorted_keys(f: np.ndarray, n_vertices: int) -> np.ndarray:
    """The distinct edge keys of faces (F, 3), sorted (np.sort, then dropping repeats: numpy's
    hash-based ``np.unique`` took seconds on the 6 M keys of a 2 M-face surface)."""
    k = np.sort(edge_keys(f, n_vertices))
    return k[np.r_[True, k[1:] != k[:-1]]] if len(k) else k


def _has_known_edge(tri: np.ndarray, known: np.ndarray, n_vertices: int) -> bool:
    """True if a cap triangle (k, 3) uses a diagonal that is already an edge of the surface."""
    key = edge_keys(tri, n_vertices)
    pos = np.clip(np.searchsorted(known, key), 0, len(known) - 1)
    hits = known[pos] == key
    # The loop's own edges are known edges too (each used once by the cap): allow exactly those.
    return int(hits.sum()) > len(tri) + 2


def cap_records(v: np.ndarray, f: np.ndarray, caps) -> tuple[Cap, ...]:
    """:class:`Cap` records of cap face ranges.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        The final (closed, outward) faces.
    caps : list of (first_face, end_face, centre_vertex or -1, n_boundary)
        As returned by :func:`cap_loops` (the face numbers must still hold in ``f``).

    Returns
    -------
    tuple of Cap
    """
    out = []
    for a, b, cidx, n in caps:
        t = v[f[a:b]]
        cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        areas = 0.5 * np.linalg.norm(cr, axis=1)
        area = float(areas.sum())
        nv = cr.sum(axis=0)
        normal = nv / (np.linalg.norm(nv) or 1.0)
        centre = v[cidx] if cidx >= 0 else (t.mean(axis=1) * areas[:, None]).sum(0) / (area or 1.0)
        out.append(
            Cap(np.array(centre, np.float64), np.array(normal, np.float64), float(np.sqrt(area / np.pi)), int(n))
        )
    return tuple(out)


def close_surface(v: np.ndarray, f: np.ndarray, name: str):
    """Cap the loops of a consistently wound surface and turn it outward.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
    name : str
        File name for the messages.

    Returns
    -------
    vertices : (V', 3) float64, mm
    faces : (F', 3) int64
        The input faces first (reversed if ``inverted``), then the caps.
    caps : list
        The cap face ranges of :func:`cap_loops`.
    inverted : bool
        The capped surface enclosed a negative volume and every face was reversed.
    """
    v, f, caps = cap_loops(v, f, name)
    inverted = signed_volume(v, f) < 0
    if inverted:
        f = f[:, ::-1].copy()
    return v, f, caps, inverted
