"""Geometry of triangle meshes: per-face normals, areas and centroids, enclosed volume, size.

Shared by the readers (:mod:`jaxcath.meshes.io`), the repair steps (:mod:`jaxcath.meshes.repair` and
its helpers), vessel-end detection (:mod:`jaxcath.anatomy.vessel_ends`) and the SynthAorta reader.
Host-side numpy only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bbox_diagonal", "face_geometry", "signed_volume"]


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
