"""Geometry of triangle meshes: per-face normals, areas and centroids, enclosed volume, size.

Shared by the readers (:mod:`jaxcath.meshes.io`), the repair steps (:mod:`jaxcath.meshes.repair` and
its helpers), vessel-end detection (:mod:`jaxcath.anatomy.vessel_ends`) and the SynthAorta reader.
Host-side numpy only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bbox_diagonal", "face_geometry", "point_triangle_distance", "signed_volume"]


def bbox_diagonal(vertices: np.ndarray) -> float:
    """Bounding-box diagonal of vertices (V, 3), in their units (0 for no vertices)."""
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))) if len(vertices) else 0.0


def face_geometry(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals, areas and centroids of triangles.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64

    Returns
    -------
    normals : (F, 3) float64
        Unit normals by the right-hand rule (zero for a degenerate face).
    areas : (F,) float64, mm^2
    centroids : (F, 3) float64, mm
    """
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    dbl = np.linalg.norm(cr, axis=1)
    n = cr / np.maximum(dbl, 1e-300)[:, None]
    return n, 0.5 * dbl, v[f].mean(axis=1)


def signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Enclosed volume of a closed surface.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64

    Returns
    -------
    volume : float, mm^3
        Positive when the normals point outward. Summed about the vertex centroid, to keep
        round-off small.
    """
    t = v[f] - v.mean(axis=0)
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """Distance from each point to the nearest of a set of triangles (brute force).

    Meant for small triangle sets (the end caps of a vessel, a few thousand faces at most):
    every point is tested against every triangle, in chunks of about ``chunk`` pairs.

    Parameters
    ----------
    points : (n, 3) float64, mm
    triangles : (k, 3, 3) float64, mm
        Corner coordinates of each triangle.

    Returns
    -------
    (n,) float64, mm (inf if there are no triangles)
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    t = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    if len(t) == 0:
        return np.full(len(p), np.inf)
    out = np.empty(len(p))
    step = max(1, chunk // len(t))
    for lo in range(0, len(p), step):
        q = p[lo : lo + step, None, :]  # (m, 1, 3) against (k, 3)
        d = q - _closest_on_triangles(q, t[:, 0], t[:, 1], t[:, 2])
        out[lo : lo + step] = np.sqrt(np.min(np.einsum("mkx,mkx->mk", d, d), axis=1))
    return out


def _closest_on_triangles(p, a, b, c):
    """Closest point of triangles (a, b, c) (k, 3) to points p (m, 1, 3): (m, k, 3), by the
    Voronoi regions of the corners, edges and face (Ericson, Real-Time Collision Detection 5.1.5);
    degenerate triangles fall back to their edges."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
    bp, cp = p - b, p - c
    d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
    d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    tiny = 1e-300
    # the face region (the general case), then the edges and corners override it where they hold
    den = va + vb + vc
    den = np.where(np.abs(den) < tiny, tiny, den)
    res = a + (vb / den)[..., None] * ab + (vc / den)[..., None] * ac
    t_ab = d1 / np.where(np.abs(d1 - d3) < tiny, tiny, d1 - d3)
    res = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[..., None], a + t_ab[..., None] * ab, res)
    t_ac = d2 / np.where(np.abs(d2 - d6) < tiny, tiny, d2 - d6)
    res = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[..., None], a + t_ac[..., None] * ac, res)
    e = (d4 - d3) + (d5 - d6)
    t_bc = (d4 - d3) / np.where(np.abs(e) < tiny, tiny, e)
    res = np.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[..., None], b + t_bc[..., None] * (c - b), res)
    res = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a + 0 * p, res)
    res = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b + 0 * p, res)
    res = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c + 0 * p, res)
    return res
