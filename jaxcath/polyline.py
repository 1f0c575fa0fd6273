"""Polylines (host-side numpy): cumulative arc length and resampling at equal arc length.

Used wherever a centre line is handled: the built-in aorta, mesh readers, centre-line
extraction, SynthAorta skeletons, the sweep's positions and the run folder.
"""

from __future__ import annotations

import numpy as np

__all__ = ["arc_length", "interp_polyline", "resample_polyline"]


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (n,) in mm of a polyline (n, d), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def interp_polyline(points: np.ndarray, s: np.ndarray, s_query: np.ndarray) -> np.ndarray:
    """Linear interpolation of a polyline (n, d) with arc length ``s`` (n,) at ``s_query`` (q,)."""
    return np.stack([np.interp(s_query, s, points[:, k]) for k in range(points.shape[1])], axis=1)


def resample_polyline(points, spacing_mm) -> np.ndarray:
    """Resample a polyline at equal arc length.

    Parameters
    ----------
    points : (n, 3) array_like, mm
        Polyline vertices, ``n >= 2`` (any dimension ``d`` works, ``(n, d)``).
    spacing_mm : float, mm
        Target spacing along the polyline.

    Returns
    -------
    (M, 3) float64, mm
        Points at equal arc length along the input polyline, ``M - 1 = max(1,
        round(L / spacing_mm))`` intervals where ``L`` is the polyline length. Both end
        points are kept exactly. The realised spacing is ``L / (M - 1)`` (measured along
        the input polyline; chords are shorter on curved parts by O(spacing^3)).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 2:
        raise ValueError(f"points must be (n, d) with n >= 2, got {p.shape}")
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be > 0, got {spacing_mm}")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 0])  # drop repeated points (zero-length segments)
    p = p[keep]
    if p.shape[0] < 2:
        raise ValueError("polyline has zero length")
    s = arc_length(p)
    n_int = max(1, int(round(s[-1] / float(spacing_mm))))
    out = interp_polyline(p, s, np.linspace(0.0, s[-1], n_int + 1))
    out[0], out[-1] = p[0], p[-1]
    return out
