"""The part chain in lane-minor layout: many problems at once, the lane axis last.

Why a second layout: under ``vmap`` the lane axis is the major one, so XLA:CPU vectorises
the minor axes, which here are 3-vectors and 3x3 frames, and most SIMD slots idle. Written
component-wise with the lane axis *last* (every array ``(..., B)``), every operation runs on
contiguous rows of B lanes: the chain is about 3x faster than ``vmap`` of
:func:`~jaxcath.catheter.kinematics.chain_points` and its Jacobian much more so
(``benchmarks/lane_profile.py``). The functions are still written for one problem; a lane
axis (or none) simply rides along at the end of every shape, by broadcasting.

Shapes: ``B`` lanes (1 for a single problem), ``NP`` parts, ``P`` samples,
``K`` actuators. Vectors are ``(3, ..., B)``, frames ``(3, 3, ..., B)`` (rows, columns).
The model is exactly :mod:`~jaxcath.catheter.kinematics`'s (tested against it).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..catheter import kinematics as kin
from ..catheter.kinematics import safe_sqrt, sinc


def cross(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cross product of (3, ...) vectors (broadcasting over the trailing axes)."""
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def matvec(R: jax.Array, v: jax.Array) -> jax.Array:
    """``R @ v`` for frames (3, 3, ...) and vectors (3, ...)."""
    return jnp.sum(R * v[None], axis=1)


def matmul(A: jax.Array, Bm: jax.Array) -> jax.Array:
    """``A @ B`` for frames (3, 3, ...)."""
    return jnp.sum(A[:, :, None] * Bm[None], axis=1)


#: Frame (3, 3, ...) of unit quaternions (4, ...), scalar first (``T(z)``): the kinematics'
#: own, a lane axis riding along.
quat_matrix = kin.quat_to_matrix


def arc_position(s: jax.Array, w: jax.Array) -> jax.Array:
    """Position (3, ...) mm after arc length ``s`` (...) mm on an arc of bending vector
    ``w`` (2, ...) 1/mm, in its proximal frame: :func:`~jaxcath.catheter.kinematics.arc_position`
    itself, with ``|w|`` summed component-wise."""
    return kin.arc_position(s, w, safe_sqrt(w[0] * w[0] + w[1] * w[1]))


def arc_rotation(s: jax.Array, w: jax.Array) -> jax.Array:
    """Frame rotation (3, 3, ...) along the same arc: Rodrigues' formula for the rotation
    vector ``s (0, -w1, w0)``, smooth at ``w = 0`` (the rotation of
    :func:`~jaxcath.catheter.kinematics.arc_transform`, tested equal).

    Written component-wise for the lane layout, with ``K^2 = o o^T - |o|^2 I`` instead of
    :func:`~jaxcath.catheter.kinematics.rotvec_to_matrix`'s 3x3 matrix product (a contraction
    over a size-3 axis per lane), from the same gradient-safe primitives (``safe_sqrt``, ``sinc``).
    """
    o = jnp.stack([jnp.zeros_like(w[0] * s), -s * w[1], s * w[0]])
    theta2 = o[1] * o[1] + o[2] * o[2]
    theta = safe_sqrt(theta2)
    a = sinc(theta)
    half = sinc(theta / 2)
    b = 0.5 * half * half
    z = jnp.zeros_like(theta)
    K = jnp.stack([jnp.stack([z, -o[2], o[1]]), jnp.stack([o[2], z, -o[0]]), jnp.stack([-o[1], o[0], z])])
    eye = jnp.eye(3, dtype=theta.dtype).reshape((3, 3) + (1,) * theta.ndim)
    K2 = o[:, None] * o[None, :] - eye * theta2
    return eye + a * K + b * K2


class Chain(NamedTuple):
    """Per-lane topology of a chain (traced arrays, lane axis last; one problem's, in
    :class:`~jaxcath.fit.problem.Problem`'s per-problem layout, has none).

    part_length : (NP, B) mm; part_actuator : (NP, B) int, -1 for rigid parts;
    sample_part : (P, B) int; sample_s : (P, B) mm.
    """

    part_length: jax.Array
    part_actuator: jax.Array
    sample_part: jax.Array
    sample_s: jax.Array


def part_bending(chain: Chain, w: jax.Array) -> jax.Array:
    """(2, NP, B) bending vector of every part from actuator vectors w (K, 2, B)."""
    K = w.shape[0]
    sel = chain.part_actuator[None] == jnp.arange(K, dtype=chain.part_actuator.dtype)[:, None, None]  # (K, NP, B)
    return jnp.sum(jnp.where(sel[:, None], w[:, :, None], 0.0), axis=0)


def select(chain: Chain, x: jax.Array) -> jax.Array:
    """Per-part values (..., NP, B) to per-sample values (..., P, B): a one-hot sum, which
    XLA:CPU runs much faster than a gather."""
    NP = chain.part_length.shape[0]
    parts = jnp.arange(NP, dtype=chain.sample_part.dtype)
    onehot = (chain.sample_part[:, None] == parts[None, :, None]).astype(x.dtype)
    return jnp.sum(onehot * x[..., None, :, :], axis=-2)


def frames(R0: jax.Array, t0: jax.Array, chain: Chain, pw: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Frames (3, 3, NP, B) and origins (3, NP, B) mm at the proximal end of every part, from
    the proximal frame R0 (3, 3, B), its origin t0 (3, B) and part bending vectors pw (2, NP, B)."""
    # every part's arc at once (one copy of the arc formulas in the program, not NP: a quarter
    # of the chunk program's size), then only the composition unrolled (NP is static and small)
    pos, rot = arc_position(chain.part_length, pw), arc_rotation(chain.part_length, pw)
    Rs, ts = [], []
    R, t = R0, t0
    for k in range(chain.part_length.shape[0]):
        Rs.append(R)
        ts.append(t)
        t = t + matvec(R, pos[:, k])
        R = matmul(R, rot[:, :, k])
    return jnp.stack(Rs, axis=-2), jnp.stack(ts, axis=-2)


def points(q: jax.Array, origin: jax.Array, w: jax.Array, chain: Chain) -> jax.Array:
    """Catheter centre-line samples (3, P, B) mm.

    Parameters
    ----------
    q : (4, B) float
        Unit quaternions of the proximal frames.
    origin : (3, B) float, mm
    w : (K, 2, B) float, 1/mm
        Actuator bending vectors in their transported frames.
    chain : Chain
    """
    return _pose(q, origin, w, chain)[0]


def _pose(q, origin, w, chain: Chain):
    """The samples (3, P, B) and what their Jacobian reuses: the proximal frame (3, 3, B), the
    parts' frames, origins and bending vectors, and each sample's frame and bending vector."""
    R0 = quat_matrix(q)
    pw = part_bending(chain, w)
    Rs, ts = frames(R0, origin, chain, pw)
    ws = select(chain, pw)
    Rsel = select(chain, Rs)
    p = select(chain, ts) + matvec(Rsel, arc_position(chain.sample_s, ws))
    return p, R0, Rs, ts, ws, Rsel


def _tangent(x: jax.Array, c: int) -> jax.Array:
    """Unit tangent along component c of a (2, ...) bending vector."""
    return jnp.zeros_like(x).at[c].set(1.0)


def points_and_jacobian(q: jax.Array, origin: jax.Array, w: jax.Array, chain: Chain) -> tuple[jax.Array, jax.Array]:
    """Samples p (3, P, B) mm and their Jacobian (3 + 2K, 3, P, B) with respect to the step:
    a body-frame rotation increment (3,), then the bending vectors ``w.reshape(2K)``.

    By the chain rule rather than forward mode through the chain: a body rotation moves a point
    by ``u_i x (p - origin)``; actuator a's bending vector moves a point of its own arc through
    the arc's local derivative, and every point distal to it rigidly with the arc's distal end
    (its twist), since later bending vectors are measured in the transported frame.
    """
    K = w.shape[0]
    NP = chain.part_length.shape[0]
    p, R0, Rs, ts, ws, Rsel = _pose(q, origin, w, chain)
    s = chain.sample_s
    d = p - origin[:, None]
    cols = [cross(R0[:, i][:, None], d) for i in range(3)]
    # an arc's own points: R_k d(local position)/dw_c, the same for every actuator
    own = [matvec(Rsel, jax.jvp(lambda v: arc_position(s, v), (ws,), (_tangent(ws, c),))[1]) for c in range(2)]
    part_index = jnp.arange(NP, dtype=chain.part_actuator.dtype)[:, None]
    for a in range(K):
        sel = chain.part_actuator == a  # (NP, B): at most one part per actuator
        pick = lambda x: jnp.sum(jnp.where(sel, x, 0.0), axis=-2)
        Ra, ta, La = pick(Rs), pick(ts), pick(chain.part_length[None])[0]
        ka = jnp.where(jnp.any(sel, axis=0), jnp.sum(jnp.where(sel, part_index, 0), axis=0, dtype=part_index.dtype), NP)
        inside = chain.sample_part == ka[None]
        distal = chain.sample_part > ka[None]
        wa = w[a]
        A = arc_rotation(La, wa)
        Rend = matmul(Ra, A)
        end = ta + matvec(Ra, arc_position(La, wa))
        for c in range(2):
            dpos = jax.jvp(lambda v: arc_position(La, v), (wa,), (_tangent(wa, c),))[1]
            dA = jax.jvp(lambda v: arc_rotation(La, v), (wa,), (_tangent(wa, c),))[1]
            M = jnp.sum(A[:, :, None] * dA[:, None], axis=0)  # A^T dA: skew, the body rate
            omega_b = 0.5 * jnp.stack([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
            omega = matvec(Rend, omega_b)
            rigid = matvec(Ra, dpos)[:, None] + cross(omega[:, None], p - end[:, None])
            cols.append(jnp.where(inside[None], own[c], 0.0) + jnp.where(distal[None], rigid, 0.0))
    return p, jnp.stack(cols)
