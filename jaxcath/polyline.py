"""Polylines (host-side numpy): cumulative arc length, resampling at equal arc length, and the
two measures a centre line is judged by (its turns, its distance to a reference line).

Used wherever a centre line is handled: the built-in aorta, mesh readers, centre-line
extraction, SynthAorta skeletons, the sweep's positions and the run folder.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "arc_length",
    "interp_polyline",
    "resample_polyline",
    "turn_angles",
    "closest_on_polyline",
    "distance_to_polyline",
]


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


def turn_angles(points, segment_mm: float = 4.0) -> np.ndarray:
    """Angles (k,) in degrees between consecutive segments of a polyline resampled at
    ``segment_mm``: how sharply a centre line turns at that scale (a 4 mm segment of an arch of
    radius 30 mm turns 7.6 degrees; a hook at a vessel end, 35-80).

    Parameters
    ----------
    points : (n, 3) array_like, mm
    segment_mm : float, mm

    Returns
    -------
    (M - 2,) float64, degrees (empty for a line of fewer than 3 resampled points).
    """
    q = resample_polyline(points, segment_mm)
    d = np.diff(q, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", d[:-1], d[1:]), -1.0, 1.0)))


def closest_on_polyline(points, line, chunk: int = 4096) -> np.ndarray:
    """The nearest point (n, 3) mm of a polyline (m, 3) mm (its segments, not only its
    vertices) to each point (n, 3) mm."""
    a = np.asarray(points, np.float64)
    b = np.asarray(line, np.float64)
    if len(b) == 1:
        return np.repeat(b, len(a), axis=0)
    p0, d = b[:-1], np.diff(b, axis=0)
    dd = np.maximum(np.einsum("mk,mk->m", d, d), 1e-300)
    out = np.empty((len(a), 3))
    for s in range(0, len(a), chunk):  # (chunk, m) at a time: bounded memory for long lines
        x = a[s : s + chunk, None] - p0[None]
        t = np.clip(np.einsum("nmk,mk->nm", x, d) / dd, 0.0, 1.0)
        k = np.argmin(np.linalg.norm(x - t[..., None] * d[None], axis=2), axis=1)
        out[s : s + chunk] = p0[k] + t[np.arange(len(k)), k, None] * d[k]
    return out


def distance_to_polyline(points, line, chunk: int = 4096) -> np.ndarray:
    """Distance (n,) mm from each point (n, 3) mm to the nearest point of a polyline (m, 3) mm
    (its segments, not only its vertices)."""
    a = np.asarray(points, np.float64)
    return np.linalg.norm(a - closest_on_polyline(a, line, chunk), axis=1)
