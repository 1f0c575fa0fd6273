"""Gradient-safe vector geometry of the discrete elastic rod: parallel transport, signed
angles, rotations about an axis and the material frame (pure JAX, one instance, 3-vectors).

Every function here is smooth wherever the rod is (no kinks of 180 degrees) and has finite
derivatives of every order at the rod's ordinary special points: a straight rod (zero
curvature: parallel tangents), zero twist, a zero load. Where a formula divides by something
that vanishes only at a degenerate configuration (two antiparallel tangents, a zero-length
edge, an angle between two zero vectors) the denominator is guarded with a double ``where``,
so the derivative there is finite instead of NaN: Newton's line search then rejects such a
trial point by its energy, and a lane never turns NaN through its gradient.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..catheter.kinematics import safe_norm

__all__ = [
    "safe_norm",
    "unit",
    "transport",
    "rotate_about",
    "safe_atan2",
    "signed_angle",
    "material_frame",
    "tan_ratio",
]


def unit(v: jax.Array) -> jax.Array:
    """``v / |v|`` (3,), with a finite derivative at ``v = 0`` (where it returns 0)."""
    n = safe_norm(v)
    return v / jnp.where(n > 0, n, 1.0)


def transport(a: jax.Array, t0: jax.Array, t1: jax.Array) -> jax.Array:
    """Parallel transport of ``a`` (3,), orthogonal to the unit tangent ``t0``, to the unit
    tangent ``t1``: the rotation about ``t0 x t1`` that takes ``t0`` to ``t1``, applied to ``a``.

    Written as ``a - (a . t1) / (1 + t0 . t1) (t0 + t1)`` (for ``a`` orthogonal to ``t0`` the
    same as Rodrigues' minimal rotation, and without a cross product or a square root): exact
    and smooth at ``t0 == t1`` (it is then the identity, with the right derivatives), undefined
    only for antiparallel tangents, where the denominator is guarded (finite value and
    derivative; a rod folded back on itself within one step is rejected by the line search).
    """
    c = 1.0 + jnp.dot(t0, t1)
    c = jnp.where(c > 1e-12, c, 1e-12)
    return a - (jnp.dot(a, t1) / c) * (t0 + t1)


def rotate_about(u: jax.Array, axis: jax.Array, angle: jax.Array) -> jax.Array:
    """``u`` (3,) rotated by ``angle`` (rad) about the unit ``axis`` (3,) (Rodrigues)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return u * c + jnp.cross(axis, u) * s + axis * (jnp.dot(axis, u) * (1.0 - c))


def safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """``atan2(y, x)`` with finite derivatives at ``(0, 0)`` (value 0 there): the angle between
    two vectors one of which vanishes (a tangent along a moment's axis) is no NaN."""
    zero = (x * x + y * y) <= 0
    return jnp.where(zero, 0.0, jnp.arctan2(jnp.where(zero, 0.0, y), jnp.where(zero, 1.0, x)))


def signed_angle(u: jax.Array, v: jax.Array, n: jax.Array) -> jax.Array:
    """Signed angle (rad) from ``u`` to ``v`` (3,) about the axis ``n`` (3,): positive for a
    counter-clockwise turn seen from the tip of ``n``. ``atan2``-based, so exact for any angle
    in (-pi, pi] and smooth at 0 (no ``acos``)."""
    return safe_atan2(jnp.dot(n, jnp.cross(u, v)), jnp.dot(u, v))


def material_frame(a1: jax.Array, t: jax.Array, theta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The material directors ``(m1, m2)`` (3,) of an edge: its reference director ``a1`` (unit,
    orthogonal to the unit tangent ``t``) turned by the material angle ``theta`` (rad) about
    ``t``; ``(t, m1, m2)`` is right-handed."""
    a2 = jnp.cross(t, a1)
    c, s = jnp.cos(theta), jnp.sin(theta)
    return c * a1 + s * a2, -s * a1 + c * a2


def tan_ratio(x: jax.Array) -> jax.Array:
    """``tan(x) / x`` (any shape, elementwise), smooth at 0 (series there, double-where): the
    rest curvature's integrated form ``2 tan(phi / 2)`` divided by ``phi``, at ``phi = 0`` too."""
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    x2 = x * x
    return jnp.where(small, 1.0 + x2 / 3.0 + 2.0 * x2 * x2 / 15.0, jnp.tan(xs) / xs)
