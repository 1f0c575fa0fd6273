"""Self-intersection of a surface, found cheaply: edges that pierce a face they do not touch.

Two triangles that cross (and are not coplanar) always have an edge of one passing through the
other, so :func:`self_intersections` casts a ray along every edge (a regular sample of at most
``max_edges`` of them on a large surface) through an Open3D ray-casting scene and counts the
edges whose first hit is a face sharing no vertex with them, well inside the edge (``t`` in
0.001-0.999 of its length) and at more than 0.6 degrees to the face's plane, so that round-off
on coplanar neighbours is not counted. A crossing hidden behind a spurious first hit is missed
on that edge; a real intersection crosses many edges. The cost is set by ``max_edges``, not
by the surface's size, unlike Open3D's ``TriangleMesh.is_self_intersecting`` (timings:
``benchmarks/README.md``).
Host-side numpy / Open3D.
"""

from __future__ import annotations

import numpy as np

from .scene import o3d_tensor
from .topology import edge_keys

__all__ = ["self_intersections", "MAX_EDGES"]

MAX_EDGES = 200_000  # edges tested at most (a regular sample beyond): bounds the check's time
_T_MARGIN = 1e-3  # a crossing must lie this far (share of the edge) from both ends
_MIN_SIN = 0.01  # and the edge must meet the face's plane at over ~0.6 degrees


def self_intersections(v: np.ndarray, f: np.ndarray, max_edges: int = MAX_EDGES):
    """Edges of a triangle surface that pass through another of its faces.

    Parameters
    ----------
    v : (V, 3) float, mm
    f : (F, 3) int
    max_edges : int
        Test every edge up to this many; a regular sample of this many beyond.

    Returns
    -------
    n_crossing : int
        Tested edges that pierce a face sharing no vertex with them (0: none found).
    n_tested : int
        Edges tested.
    n_edges : int
        Edges of the surface.
    where : (3,) float64 or None
        One crossing point (mm), for the message.
    """
    import open3d as o3d

    v = np.asarray(v, np.float64)
    f = np.asarray(f, np.int64)
    n = len(v)
    keys = np.sort(edge_keys(f, n))
    keys = keys[np.r_[True, keys[1:] != keys[:-1]]] if len(keys) else keys
    n_edges = len(keys)
    if n_edges > max_edges:
        keys = keys[np.linspace(0, n_edges - 1, max_edges).astype(np.int64)]
    a, b = keys // n, keys % n
    if len(keys) == 0:
        return 0, 0, n_edges, None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d_tensor(np.ascontiguousarray(v, np.float32)), o3d_tensor(np.ascontiguousarray(f, np.uint32)))
    d = v[b] - v[a]
    # from just past a, the first face hit before b: the two faces on the edge lie along the ray
    # (parallel, not hit); a face through a vertex of the edge is a neighbour, not a crossing
    rays = np.concatenate([v[a] + _T_MARGIN * d, d], axis=1).astype(np.float32)
    hits = scene.cast_rays(o3d_tensor(rays))
    t = hits["t_hit"].numpy().astype(np.float64) + _T_MARGIN  # share of the edge from a
    ray = np.flatnonzero(t < 1.0 - _T_MARGIN)
    face = hits["primitive_ids"].numpy().astype(np.int64)[ray]
    t = t[ray]
    tri = f[face]
    apart = ~((tri == a[ray, None]).any(axis=1) | (tri == b[ray, None]).any(axis=1))
    t, ray, face = t[apart], ray[apart], face[apart]
    p = v[f[face]]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    du = d[ray] / np.maximum(np.linalg.norm(d[ray], axis=1), 1e-300)[:, None]
    sin = np.abs(np.einsum("ij,ij->i", du, nrm)) / np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)
    cross = sin > _MIN_SIN
    crossing = ray[cross]
    where = None
    if len(crossing):
        k = np.flatnonzero(cross)[0]
        where = v[a[ray[k]]] + t[k] * d[ray[k]]
    return int(len(crossing)), int(len(keys)), int(n_edges), where
