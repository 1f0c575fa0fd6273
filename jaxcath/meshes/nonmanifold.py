"""Non-manifold edges split apart where the surface says how (step 4 of repair).

Printed phantoms and CAD exports carry edges with three or more faces: a connector stub glued
onto a rim, a fin left by a boolean at a branch junction, a vessel touching itself, or two walls
welded together where they meet at an acute angle (the exporter merged vertices closer than its
tolerance). Around such an edge the faces, sorted by angle about it, alternate between facing
toward and away from each wedge of space between them when the surface is consistently wound.
:func:`split_nonmanifold` pairs each face with its neighbour across the wedge both face into
(the open side: lumen or outside space) and gives every pair its own copy of the edge and of the
vertices at its ends. Pairing across the open side keeps each space sealed: where a lumen wall
touches an outer wall at a zero-thickness spot, the lumen wall goes on as one surface and the
outer wall as another, so the lumen stays closed once the outer wall is removed. A face with no
partner (a stub or a fin, which bounds nothing) is cut loose there, and the later steps drop it
with the small piece it belongs to.

Edges whose faces do not alternate (a soup with flipped faces, a sheet glued along an edge) are
left alone for :func:`jaxcath.meshes.topology.resolve_nonmanifold`, which keeps sheets largest
first. Host-side numpy / scipy.
"""

from __future__ import annotations

import numpy as np

from .topology import edge_table

__all__ = ["split_nonmanifold"]


def split_nonmanifold(v: np.ndarray, f: np.ndarray):
    """Split every non-manifold edge whose faces alternate in orientation around it.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        Merged, duplicate-free triangles.

    Returns
    -------
    vertices : (V', 3) float64, mm
        ``v`` plus a copy of each vertex split off (copies coincide with their original).
    faces : (F, 3) int64
        The same faces in the same order, re-indexed onto the split vertices.
    n_split : int
        Number of non-manifold edges split.

    A face whose partner is missing at one edge is cut loose there, not dropped: stubs and fins
    become pieces of their own, which :func:`jaxcath.meshes.topology.keep_largest` removes.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = edge_table(f, len(v))
    nm = np.flatnonzero(e.count > 2)
    if len(nm) == 0:
        return v, f, 0
    src = f.ravel()
    dst = f[:, [1, 2, 0]].ravel()
    third = f[:, [2, 0, 1]].ravel()
    h1, h2 = e.pairs()
    join_a, join_b = [h1], [h2]
    split_vertices = []
    for edge in nm:
        hs = e.order[e.start[edge] : e.start[edge] + e.count[edge]]
        pa, pb = _pairs_around(v, src, dst, third, hs)
        if pa is None or pb is None:  # not alternating: keep the faces joined, for the sheet rule
            join_a.append(np.full(len(hs) - 1, hs[0]))
            join_b.append(hs[1:])
            continue
        join_a.append(pa)
        join_b.append(pb)
        split_vertices.append([src[hs[0]], dst[hs[0]]])
    if not split_vertices:
        return v, f, 0
    ha, hb = np.concatenate(join_a), np.concatenate(join_b)
    # corners (3 * face + slot) of the same vertex in two faces joined across an edge
    same = src[ha] == src[hb]
    slot = lambda h, nxt: 3 * (h // 3) + (h % 3 + nxt) % 3  # noqa: E731  (0: src corner, 1: dst)
    ca = np.concatenate([slot(ha, 0), slot(ha, 1)])
    cb = np.concatenate([np.where(same, slot(hb, 0), slot(hb, 1)), np.where(same, slot(hb, 1), slot(hb, 0))])
    n_c = 3 * len(f)
    g = coo_matrix((np.ones(len(ca)), (ca, cb)), shape=(n_c, n_c))
    _, comp = connected_components(g, directed=False)
    vid = f.ravel()
    at_split = np.zeros(len(v), bool)
    at_split[np.unique(np.asarray(split_vertices))] = True
    # only the ends of split edges are divided into their fans; every other vertex stays whole
    label = np.where(at_split[vid], comp + len(v), vid)
    uniq, first, inv = np.unique(label, return_index=True, return_inverse=True)
    return v[vid[first]], inv.reshape(-1, 3).astype(np.int64), len(split_vertices)


def _pairs_around(v, src, dst, third, hs):
    """The half-edges (a, b) paired across the open wedges around one edge, or (None, None) if
    the faces do not alternate (or some face has no partner).

    A face running the edge's reference direction i -> j has its normal turning positively
    about the axis j - i (the normal is (j - i) x (k - i) for its third vertex k). So walking
    round the edge, a wedge between a face turning positively and the next one turning
    negatively is open space that both face into: those two bound it together.
    """
    i, j = src[hs[0]], dst[hs[0]]
    turn = np.where(src[hs] == i, 1, -1)
    axis = v[j] - v[i]
    axis = axis / max(np.linalg.norm(axis), 1e-300)
    d = v[third[hs]] - v[i]
    d -= (d @ axis)[:, None] * axis
    u = d[0] / max(np.linalg.norm(d[0]), 1e-300)
    w = np.cross(axis, u)
    order = np.argsort(np.arctan2(d @ w, d @ u), kind="stable")
    hs, turn = hs[order], turn[order]
    nxt = np.roll(np.arange(len(hs)), -1)
    start = (turn == 1) & (turn[nxt] == -1)
    if 2 * int(start.sum()) != len(hs):
        return None, None
    return hs[start], hs[nxt][start]
