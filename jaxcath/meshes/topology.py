"""Topology of triangle surfaces: the edge table, and the clean-up and winding steps of repair.

:func:`edge_table` is the one edge/face map of the package: which faces share each edge, how
many, and in which direction each runs. On it are built the steps of
:func:`jaxcath.meshes.repair.repair_mesh` that change the connectivity but not the shape: merging
coincident vertices, dropping degenerate, duplicate and unreferenced elements, resolving
non-manifold edges, keeping the largest piece, making the winding consistent, and the final
closed-surface check. Host-side numpy / scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import JaxcathError
from .geometry import face_geometry

__all__ = [
    "EdgeTable",
    "edge_table",
    "edge_keys",
    "euler_characteristic",
    "merge_vertices",
    "drop_degenerate",
    "drop_duplicates",
    "drop_unreferenced",
    "keep_largest",
    "large_pieces",
    "resolve_nonmanifold",
    "orient",
    "check_closed",
]


# --------------------------------------------------------------------------------------------
# edge table
# --------------------------------------------------------------------------------------------


def edge_keys(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(3F,) int64 key of the undirected edge of each half-edge of faces (F, 3) int64.

    Half-edge ``3 i + j`` runs f[i, j] -> f[i, j+1]; its key is ``lo * n_vertices + hi`` of its
    two vertex indices, so keys sort by (lower, higher) vertex.
    """
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    return np.minimum(a, b) * np.int64(n_vertices) + np.maximum(a, b)


@dataclass
class EdgeTable:
    """Undirected edges of a triangle list; half-edge ``3 i + j`` runs f[i, j] -> f[i, j+1].

    Attributes
    ----------
    eid : (3F,) int64
        Edge id of each half-edge (edges numbered by (lower, higher) vertex).
    count : (E,) int64
        Number of half-edges (faces) on each edge.
    fwd : (3F,) bool
        The half-edge runs from the lower to the higher vertex index.
    order : (3F,) int64
        Half-edges sorted by edge id (stable).
    start : (E,) int64
        First position of each edge in ``order``.
    """

    eid: np.ndarray
    count: np.ndarray
    fwd: np.ndarray
    order: np.ndarray
    start: np.ndarray

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The two half-edges (h1, h2), each (P,) int64, of every edge shared by exactly two
        faces."""
        two = np.flatnonzero(self.count == 2)
        s = self.start[two]
        return self.order[s], self.order[s + 1]

    def adjacent_faces(self) -> np.ndarray:
        """Pairs of faces (P, 2) int64 sharing an edge, ordered by edge.

        A two-face edge gives one pair; an edge shared by k > 2 faces gives the k - 1 pairs
        of faces consecutive in (corner slot j, face index) order, which is enough for
        grouping faces.
        """
        h = np.arange(len(self.eid))
        n_f = max(len(h) // 3, 1)
        # one int64 key for (edge, slot, face): a single argsort instead of a three-key lexsort
        srt = np.argsort(self.eid * (3 * n_f) + (h % 3) * n_f + h // 3)
        i = np.flatnonzero(self.eid[srt[1:]] == self.eid[srt[:-1]])
        return np.stack([srt[i] // 3, srt[i + 1] // 3], axis=1)

    def face_graph(self, n_faces: int):
        """Symmetric (F, F) sparse CSR adjacency of faces sharing a two-face edge."""
        from scipy.sparse import coo_matrix

        h1, h2 = self.pairs()
        a, b = h1 // 3, h2 // 3
        return coo_matrix(
            (np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(n_faces, n_faces)
        ).tocsr()


def edge_table(faces: np.ndarray, n_vertices: int) -> EdgeTable:
    """Edge table of faces (F, 3) int64 over ``n_vertices`` vertices."""
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    keys = edge_keys(faces, n_vertices)
    # one stable sort gives the order, the edge ids and the counts (np.unique would sort again)
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    new = np.ones(len(ks), bool)
    new[1:] = ks[1:] != ks[:-1]
    start = np.flatnonzero(new)
    count = np.diff(np.append(start, len(ks)))
    eid = np.empty(len(ks), np.int64)
    eid[order] = np.cumsum(new) - 1
    return EdgeTable(eid, count, a < b, order, start)


def euler_characteristic(f: np.ndarray, n_vertices: int) -> int:
    """V - E + F of the surface (F, 3), counting only the vertices its faces use."""
    keys = np.sort(edge_keys(f, n_vertices))
    n_edges = int(np.count_nonzero(keys[1:] != keys[:-1])) + (len(keys) > 0)
    n_used = int(np.count_nonzero(np.bincount(f.ravel(), minlength=n_vertices)))
    return n_used - n_edges + len(f)


# --------------------------------------------------------------------------------------------
# clean-up (repair steps 1-5)
# --------------------------------------------------------------------------------------------


def _row_groups(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Groups of equal rows of x (n, 3) int64: the lowest row index of each group (G,), and each
    row's group (n,), groups in no particular order.

    Rows are sorted by a 64-bit hash (one integer sort, several times faster than ``np.unique``
    over 24-byte rows, which dominated the repair of a 2 M-face STL); a hash shared by two
    different rows, checked for, falls back to ``np.unique``.
    """
    x = np.ascontiguousarray(x, np.int64).reshape(-1, 3)
    h = np.zeros(len(x), np.uint64)
    for k in range(3):  # splitmix64's finaliser over the columns: float32 data leaves 29 zero bits
        h = h ^ x[:, k].view(np.uint64)
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        h = h ^ (h >> np.uint64(31))
    order = np.argsort(h, kind="stable")
    hs = h[order]
    new = np.ones(len(x), bool)
    new[1:] = hs[1:] != hs[:-1]
    gid = np.cumsum(new) - 1
    lead = order[new]  # stable sort: the first row of each group
    xo = x[order]
    if np.any((xo[1:] != xo[:-1]).any(axis=1) & ~new[1:]):  # a hash collision: the exact method
        _, lead, inv = np.unique(x.view(np.dtype((np.void, 24))).ravel(), return_index=True, return_inverse=True)
        return lead, inv.ravel()
    inv = np.empty(len(x), np.int64)
    inv[order] = gid
    return lead, inv


def merge_vertices(v: np.ndarray, f: np.ndarray, tol: float):
    """Merge vertices closer than ``tol`` (mm); the rest keep their order.

    Parameters
    ----------
    v : (V, 3) float, mm
    f : (F, 3) int64
    tol : float, mm
        Vertices closer than this (transitively) become one.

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
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled, no stub)

    # Exact duplicates first (cheap, and most STL soups have only those); + 0.0 makes -0.0
    # and 0.0 the same bytes.
    vc = np.ascontiguousarray(np.asarray(v, np.float64) + 0.0)
    first, inv = _row_groups(vc.view(np.int64))
    u = vc[first]
    label = np.arange(len(u))
    if tol > 0 and len(u) > 1:
        pairs = cKDTree(u).query_pairs(tol, output_type="ndarray")
        if len(pairs):
            g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(u),) * 2)
            _, label = connected_components(g, directed=False)
    group = label[inv]  # group of every input vertex
    n_new = int(group.max()) + 1 if len(group) else 0
    lead = np.full(n_new, len(v), np.int64)
    np.minimum.at(lead, group, np.arange(len(v)))  # first input vertex of each group
    order = np.argsort(lead, kind="stable")
    rank = np.empty(n_new, np.int64)
    rank[order] = np.arange(n_new)
    return vc[lead[order]], rank[group][f], len(v) - n_new


def drop_degenerate(v: np.ndarray, f: np.ndarray, area_tol: float):
    """Drop faces with a repeated corner or area <= ``area_tol`` (mm^2).

    Returns the kept faces (F', 3) int64 (in order) and the number dropped.
    """
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    _, area, _ = face_geometry(v, f)
    keep = ~rep & (area > area_tol)
    return f[keep], int((~keep).sum())


def drop_duplicates(f: np.ndarray):
    """Drop faces (F, 3) with the same corner set as an earlier face (either winding).

    Returns the kept faces (F', 3) int64 (in order) and the number dropped.
    """
    first, _ = _row_groups(np.sort(f, axis=1))
    keep = np.sort(first)
    return f[keep], len(f) - len(keep)


def drop_unreferenced(v: np.ndarray, f: np.ndarray):
    """Drop vertices (V, 3) no face (F, 3) uses.

    Returns the kept vertices (V', 3) (in order), the faces (F, 3) int64 renumbered to them,
    and the number dropped.
    """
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


def keep_largest(f: np.ndarray, n_vertices: int):
    """Keep the faces (F, 3) of the largest vertex-connected piece.

    Returns the kept faces (F', 3) int64 (in order) and the number of pieces dropped.
    """
    lab = _face_components(f, n_vertices)
    sizes = np.bincount(lab)
    n_pieces = int((sizes > 0).sum())
    return f[lab == np.argmax(sizes)], n_pieces - 1


def large_pieces(f: np.ndarray, n_vertices: int, share: float = 0.5) -> list[np.ndarray]:
    """Faces (indices into f (F, 3)) of every vertex-connected piece with at least ``share`` of
    the largest piece's faces, the one :func:`keep_largest` keeps first, then by size."""
    lab = _face_components(f, n_vertices)
    sizes = np.bincount(lab)
    big = int(np.argmax(sizes))
    rest = [int(c) for c in np.argsort(-sizes, kind="stable") if c != big and sizes[c] >= share * sizes[big]]
    return [np.flatnonzero(lab == c) for c in [big, *rest]]


def resolve_nonmanifold(f: np.ndarray, n_vertices: int):
    """Drop faces (F, 3) until no edge has more than two.

    The faces are grouped into sheets connected through two-face edges; sheets are accepted
    largest first unless they would put a third face on an edge. For a surface with a
    double-sided fin or a flange glued on along an edge, this keeps the big surface and the
    pieces that continue it, and drops the fin.

    Returns
    -------
    faces : (F', 3) int64
    dropped : int
    """
    from scipy.sparse.csgraph import connected_components

    e = edge_table(f, n_vertices)
    if len(e.count) == 0 or e.count.max() <= 2:
        return f, 0
    F = len(f)
    n_sheets, sheet = connected_components(e.face_graph(F), directed=False)
    face_of = np.arange(3 * F) // 3
    by_sheet = np.argsort(sheet[face_of], kind="stable")  # half-edges grouped by sheet
    bounds = np.concatenate([[0], np.cumsum(np.bincount(sheet[face_of], minlength=n_sheets))])
    use = np.zeros(len(e.count), np.int64)
    keep = np.zeros(n_sheets, bool)
    for k, s in enumerate(np.argsort(-np.bincount(sheet, minlength=n_sheets), kind="stable")):
        ids, c = np.unique(e.eid[by_sheet[bounds[s] : bounds[s + 1]]], return_counts=True)
        if k == 0 or np.all(use[ids] + c <= 2):
            use[ids] += c
            keep[s] = True
    mask = keep[sheet]
    return f[mask], int((~mask).sum())


# --------------------------------------------------------------------------------------------
# winding and the final check (repair steps 6 and 10)
# --------------------------------------------------------------------------------------------


def orient(f: np.ndarray, n_vertices: int, name: str):
    """Make the winding of faces (F, 3) consistent across every two-face edge.

    A breadth-first tree over the face adjacency (one tree per edge-connected piece, hung
    under a virtual root) fixes each face's flip relative to its parent; the flips are then
    accumulated to the root by pointer jumping (log-depth numpy steps, no Python loop over
    faces).

    Returns
    -------
    faces : (F, 3) int64, rewound
    flip : (F,) bool
        Faces that were reversed.

    Raises
    ------
    JaxcathError
        The surface is non-orientable (``name`` is the file name for the message).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    F = len(f)
    e = edge_table(f, n_vertices)
    h1, h2 = e.pairs()
    a, b = h1 // 3, h2 // 3
    rel = e.fwd[h1] == e.fwd[h2]  # True: the two faces disagree, exactly one must flip
    _, comp = connected_components(e.face_graph(F), directed=False)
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
        raise JaxcathError(
            f"{name}: the surface is non-orientable ({bad} edges cannot be wound "
            "consistently, e.g. a Moebius-like fold); repair the segmentation in "
            "a mesh editor"
        )
    return f, flip


def check_closed(v: np.ndarray, f: np.ndarray, name: str) -> None:
    """Raise a :class:`JaxcathError` (naming file ``name``) unless every edge of the surface
    (vertices (V, 3), faces (F, 3)) has exactly two faces that run it in opposite directions."""
    e = edge_table(f, len(v))
    nm = int((e.count > 2).sum())
    if nm:
        raise JaxcathError(
            f"{name}: non-manifold edges remain ({nm}, three or more faces on one "
            "edge); repair the segmentation in a mesh editor"
        )
    n_open = int((e.count == 1).sum())
    if n_open:
        raise JaxcathError(
            f"{name}: open edges remain after capping ({n_open}); repair the segmentation in a mesh editor"
        )
    h1, h2 = e.pairs()
    bad = int(np.sum(e.fwd[h1] == e.fwd[h2]))
    if bad:
        raise JaxcathError(
            f"{name}: inconsistent winding remains on {bad} edges; repair the segmentation in a mesh editor"
        )
