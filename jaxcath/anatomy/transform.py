"""Anatomy transforms: a uniform scale and a lumen-radius scale (``aorta.scale``,
``aorta.radius_scale``).

Both act after the centre line is found, so the positions of a study stay the same points of
the vessel and a small change of either is a small change of every result (what finite
differences and sensitivities need). The same maps, written for one point, are what
:mod:`jaxcath.study.sensitivity` differentiates:

* radius: a wall point ``x`` with nearest centre-line point ``m(x)`` goes to
  ``m + r (x - m)`` (the centre line is unchanged);
* scale: every point goes to ``o + s (x - o)``, ``o`` the centre of the centre line's
  bounding box (which neither map moves, so the maps compose in either order and a derivative
  at any anatomy uses the same ``o``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..polyline import closest_on_polyline
from .aorta import Aorta

__all__ = ["scale_centre", "wall_feet", "transform_anatomy"]


def scale_centre(centerline: np.ndarray) -> np.ndarray:
    """(3,) mm: the fixed point of ``aorta.scale``, the centre of the centre line's bounding box."""
    v = np.asarray(centerline, np.float64)
    return 0.5 * (v.min(axis=0) + v.max(axis=0))


def wall_feet(points: np.ndarray, centerline: np.ndarray) -> np.ndarray:
    """(n, 3) mm: each wall point's nearest point of the centre line (``aorta.radius_scale``
    moves it along the line between the two)."""
    return closest_on_polyline(points, centerline)


def transform_anatomy(aorta: Aorta, scale: float = 1.0, radius_scale: float = 1.0) -> Aorta:
    """The anatomy with its lumen radius scaled by ``radius_scale`` about the centre line, then
    everything scaled by ``scale`` about :func:`scale_centre`."""
    if scale == 1.0 and radius_scale == 1.0:
        return aorta
    v, cl = aorta.vertices, aorta.centerline
    notes = list(aorta.notes)
    if radius_scale != 1.0:
        m = wall_feet(v, cl)
        v = m + radius_scale * (v - m)
        notes.append(f"lumen radius scaled by {radius_scale:g} about the centre line (aorta.radius_scale)")
    radius = None if aorta.radius is None else aorta.radius * radius_scale * scale
    if scale != 1.0:
        o = scale_centre(cl)
        v = o + scale * (v - o)
        cl = o + scale * (cl - o)
        notes.append(f"anatomy scaled by {scale:g} about its centre line's bounding-box centre (aorta.scale)")
    return replace(aorta, vertices=v, centerline=cl, radius=radius, notes=tuple(notes))
