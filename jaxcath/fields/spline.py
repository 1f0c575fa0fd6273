"""The wall's signed distance as a cubic B-spline: twice continuously differentiable, in JAX.

The trilinear field of :mod:`jaxcath.fields.sdf` is continuous, but its gradient jumps on
every voxel face and its Hessian is zero inside a voxel. That is enough for a penetration
measure; a Newton solve whose contact force is ``lambda * grad(sdf)`` needs more: a normal
that turns smoothly as a node slides along the wall, and a curvature of the wall in the
Hessian. :func:`spline_field` turns the same grid into the coefficients of the cubic B-spline
that interpolates it (SciPy's prefilter, on the host, once per anatomy), and
:func:`sample_spline` evaluates it at one point in JAX (64 coefficients, pure, ``jit``/``vmap``
and ``jax.hessian`` safe). The spline passes through every voxel value, so it keeps the
grid's accuracy where the grid holds exact distances (the narrow band) and is C2 inside
the grid's box.

Past the grid's edge the field is the value at the nearest point of the grid plus the
distance to it, so it keeps growing away from the grid (its gradient points outwards, and a
contact force ``-lambda grad sdf`` back in; a clamped field would be flat there and push
nothing back). There the field is continuous but its gradient is not (it jumps to the unit
outward normal on the box's faces): the box lies ``band_mm + 2 spacing_mm`` past the mesh, far
outside any vessel, so only a node already far astray sees it.
"""

from __future__ import annotations

from typing import NamedTuple, cast

import jax.numpy as jnp
import numpy as np
from jax import lax

from .sdf import SdfGrid

__all__ = ["SplineField", "spline_field", "sample_spline", "spline_weights"]

#: Layers padded around the grid before the prefilter, by odd reflection (linear
#: extrapolation: a linear field stays linear). The prefilter's boundary effect decays by
#: about 0.27 per voxel, so 6 layers keep it below 4e-4 of a voxel's value change at the
#: grid's own edge and far below that inside.
PAD = 6


class SplineField(NamedTuple):
    """Cubic B-spline coefficients of a grid (host side, numpy).

    Attributes
    ----------
    origin : (3,) float64, mm
        Centre of coefficient (0, 0, 0): the grid's origin less ``PAD`` voxels.
    spacing : float, mm
        Voxel edge length.
    coefficients : (nx + 2 PAD, ny + 2 PAD, nz + 2 PAD) float32 or float64
        The B-spline coefficients whose spline interpolates the padded grid.
    lo, hi : (3,) float64, mm
        The first and last voxel centres of the original grid: the box the spline is
        evaluated in (points beyond it are measured from their nearest point in the box).
    """

    origin: np.ndarray
    spacing: float
    coefficients: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def spline_field(grid: SdfGrid, dtype: type[np.floating] = np.float32) -> SplineField:
    """The cubic B-spline through a grid's values (host, SciPy's ``spline_filter``).

    Parameters
    ----------
    grid : SdfGrid
        From :func:`jaxcath.fields.sdf.build_sdf` (or any regular grid of values, mm).
    dtype : numpy dtype
        Of the coefficients (float32 for sweeps, float64 for tests).

    Returns
    -------
    SplineField
    """
    from scipy import ndimage

    values = np.asarray(grid.values, np.float64)
    padded = np.pad(values, PAD, mode="reflect", reflect_type="odd")
    # scipy ships no stubs and infers a union: with an array in, an array comes out
    coeffs = cast(np.ndarray, ndimage.spline_filter(padded, order=3, mode="mirror"))
    origin = np.asarray(grid.origin, np.float64)
    hi = origin + grid.spacing * (np.asarray(values.shape) - 1)
    return SplineField(
        origin=origin - PAD * grid.spacing,
        spacing=float(grid.spacing),
        coefficients=coeffs.astype(dtype),
        lo=origin,
        hi=hi,
    )


def spline_weights(t):
    """The cubic B-spline's four weights at fraction t in [0, 1) of a voxel.

    Parameters
    ----------
    t : (...) float
        Position past the voxel's lower knot, in voxels.

    Returns
    -------
    (..., 4) float
        Weights of the knots i - 1, i, i + 1, i + 2; they sum to 1.
    """
    t2 = t * t
    t3 = t2 * t
    u = 1.0 - t
    return jnp.stack(
        [u * u * u / 6.0, (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0, (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0, t3 / 6.0],
        axis=-1,
    )


def sample_spline(coefficients, origin, spacing, lo, hi, point):
    """The spline's value at one point (JAX; pure; ``vmap`` it over points).

    Parameters
    ----------
    coefficients : (nx, ny, nz) jax array
        :attr:`SplineField.coefficients`.
    origin, lo, hi : (3,) float, mm
        :attr:`SplineField.origin`, ``.lo``, ``.hi``.
    spacing : float, mm
    point : (3,) float jax array, mm

    Returns
    -------
    () jax array, mm, in the point's dtype: the signed distance (negative inside). Past the
    grid's box, the value at the nearest point of the box plus the distance to it.
    """
    point = jnp.asarray(point)
    dtype = point.dtype
    c = jnp.asarray(coefficients).astype(dtype)
    lo = jnp.asarray(lo, dtype)
    hi = jnp.asarray(hi, dtype)
    # not jnp.clip: its gradient halves on the box's faces (max/min share a tie)
    inside = jnp.where(point < lo, lo, jnp.where(point > hi, hi, point))
    off = point - inside
    # the distance past the box, with a gradient that is finite (zero) at zero
    d2 = jnp.sum(off * off)
    safe = jnp.where(d2 > 0, d2, 1.0)
    past = jnp.where(d2 > 0, jnp.sqrt(safe), 0.0)
    g = (inside - jnp.asarray(origin, dtype)) / jnp.asarray(spacing, dtype)
    shape = jnp.asarray(c.shape, jnp.int32)
    # knots i-1 .. i+2 must exist: the box starts PAD >= 1 knots in and ends PAD >= 2 before the end
    i = jnp.clip(jnp.floor(g).astype(jnp.int32), 1, shape - 3)
    t = g - i.astype(dtype)
    w = spline_weights(t)  # (3, 4)
    start = i - 1
    block = lax.dynamic_slice(c, (start[0], start[1], start[2]), (4, 4, 4))
    value = jnp.einsum("i,j,k,ijk->", w[0], w[1], w[2], block)
    return value + past
