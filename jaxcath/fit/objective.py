"""Eq. (4): the bidirectional point-to-curve mean squared distance, and its residual form.

One problem is one configuration at one aorta position: catheter centre line ``C1'`` (P points,
masked) against the restricted aorta centre line ``C2,r`` (a window of T points from ``q_j``,
masked). Everything here is for one problem; callers ``vmap``.

The solver minimises eq. (4) as a sum of squared *vector* residuals so that Gauss-Newton
applies: for each point, the vector to its closest point on the other curve, weighted so that
``sum(r**2) == F``. Closest points are found in two steps: the nearest vertex (eq. 3), then
the closer of the two polyline segments beside it (``distance="segment"``); the nearest-vertex
choice is frozen within a solver iteration (it is piecewise constant anyway) while the
projection onto the segment stays differentiable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_BIG = 1e12


def pairwise_sq(a: jax.Array, b: jax.Array) -> jax.Array:
    """Squared distances between point sets a (n, 3) and b (m, 3), shape (n, m)."""
    return jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)


def point_to_point_objective(p: jax.Array, pmask: jax.Array, q: jax.Array, qmask: jax.Array) -> jax.Array:
    """Eq. (4) exactly as written, with eq. (3) point-to-point distances.

    Parameters
    ----------
    p : (P, 3) float, mm
        Catheter centre line; ``pmask`` (P,) bool marks real points.
    q : (T, 3) float, mm
        Restricted aorta centre line ``C2,r``; ``qmask`` (T,) bool.

    Returns
    -------
    () float, mm^2
    """
    d2 = pairwise_sq(p, q)
    valid = pmask[:, None] & qmask[None, :]
    d2 = jnp.where(valid, d2, _BIG)
    n = jnp.maximum(jnp.sum(pmask), 1).astype(d2.dtype)
    t = jnp.maximum(jnp.sum(qmask), 1).astype(d2.dtype)
    fwd = jnp.sum(jnp.where(pmask, jnp.min(d2, axis=1), 0.0)) / n
    bwd = jnp.sum(jnp.where(qmask, jnp.min(d2, axis=0), 0.0)) / t
    return 0.5 * (fwd + bwd)


def closest_on_segment(x: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    ab = b - a
    t = jnp.clip(jnp.dot(x - a, ab) / (jnp.dot(ab, ab) + 1e-12), 0.0, 1.0)
    return a + t * ab


def segment_end(curve: jax.Array, mask: jax.Array, g: jax.Array) -> tuple[jax.Array, jax.Array]:
    """End points of segment g; a segment past the last real point degenerates to a point."""
    last = curve.shape[0] - 1
    g1 = jnp.minimum(g + 1, last)
    b = jnp.where(mask[g1], curve[g1], curve[g])
    return curve[g], b


def refine_segments(x: jax.Array, curve: jax.Array, mask: jax.Array, nearest: jax.Array) -> jax.Array:
    """Closest segment of ``curve`` (m, 3) for points x (n, 3) whose nearest real vertex is
    ``nearest`` (n,): the closer of the segments before and after that vertex."""
    prev = jnp.maximum(nearest - 1, 0)

    def dist(xi, g):
        s0, s1 = segment_end(curve, mask, g)
        return jnp.sum((xi - closest_on_segment(xi, s0, s1)) ** 2)

    d_prev = jax.vmap(dist)(x, prev)
    d_next = jax.vmap(dist)(x, nearest)
    return jnp.where(d_prev < d_next, prev, nearest)


def correspondences(
    p: jax.Array, pmask: jax.Array, q: jax.Array, qmask: jax.Array, segment: bool
) -> tuple[jax.Array, jax.Array]:
    """Closest segments both ways between curves p (P, 3) and q (T, 3), from one distance matrix.

    Returns (P,) indices into q's segments and (T,) indices into p's segments (with
    ``segment=False``, the nearest vertices). Not differentiable (a discrete choice).
    """
    d2 = pairwise_sq(p, q)
    a_p = jnp.argmin(jnp.where(qmask[None, :], d2, _BIG), axis=1)
    a_q = jnp.argmin(jnp.where(pmask[:, None], d2, _BIG), axis=0)
    if not segment:
        return a_p, a_q
    return refine_segments(p, q, qmask, a_p), refine_segments(q, p, pmask, a_q)


def half_mean_weights(mask: jax.Array, dtype) -> jax.Array:
    """(n,) weights ``sqrt(1 / (2 n_real))`` of float ``dtype`` on real points, 0 on padding: the
    squared sum of weighted residuals is one half-term of eq. (4). A trailing lane axis (n, B)
    rides along."""
    n = jnp.maximum(jnp.sum(mask, axis=0), 1).astype(dtype)
    return jnp.where(mask, jnp.sqrt(0.5 / n), jnp.zeros((), dtype))


def point_residual(xi: jax.Array, curve: jax.Array, cmask: jax.Array, g: jax.Array, segment: bool) -> jax.Array:
    """Unweighted vector (3,) from point ``xi`` to its frozen segment (or vertex) g of ``curve``."""
    if segment:
        s0, s1 = segment_end(curve, cmask, g)
        return xi - closest_on_segment(xi, s0, s1)
    return xi - curve[g]


def curve_residuals(
    x: jax.Array, xmask: jax.Array, curve: jax.Array, cmask: jax.Array, seg: jax.Array, segment: bool
) -> jax.Array:
    """Vector residuals (n, 3) from each point of x to its frozen segment of ``curve``,
    weighted by :func:`half_mean_weights`."""
    one = jax.vmap(lambda xi, g: point_residual(xi, curve, cmask, g, segment))
    return one(x, seg) * half_mean_weights(xmask, x.dtype)[:, None]
