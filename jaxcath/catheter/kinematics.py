"""Catheter kinematics: quaternions, constant-curvature arcs and the part chain (pure JAX).

Every function here is written for one instance and is ``vmap``-ped by its callers.

Conventions
-----------
Each part has a local frame (u, v, n) at its proximal end: u the tangent, v and n spanning the
cross-section, ``n = u x v``; in local coordinates u = e1, v = e2, n = e3. The catheter's
proximal frame is the rotation ``T(z)`` of the unit quaternion ``z = (z0, z1, z2, z3)``
(scalar first) applied to the world axes, so ``u0 = T(z) e1`` (eq. 6).

An actuator's state is its *bending vector* ``w = kappa (cos eta, sin eta)`` (1/mm) in its
proximal frame: curvature ``kappa = 1/R`` and bending-plane angle ``eta`` about u. Using w
instead of (R, eta) makes the straight actuator (``w = 0``) an ordinary, smooth point of the
parameter space: no division by ``kappa``, no undefined ``eta``. Frames are carried along the
chain by parallel transport (an arc rotates its frame about its binormal only), so a later
actuator's w is measured in the frame transported to it; :func:`paper_eta` converts to the
paper's convention in which each actuator also twists the frame by its eta.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def safe_sqrt(x: jax.Array) -> jax.Array:
    """Square root (any shape, elementwise) whose derivative is finite (zero) at 0 (double-where):
    a norm at the origin, a straight arc (``w = 0``), is an ordinary point of a Jacobian."""
    is_zero = x <= 0
    return jnp.where(is_zero, 0.0, jnp.sqrt(jnp.where(is_zero, 1.0, x)))


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """Euclidean norm whose gradient is finite (zero) at the origin."""
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims))


def sinc(x: jax.Array) -> jax.Array:
    """Unnormalised sinc ``sin(x)/x`` (any shape, elementwise): smooth at 0 with finite
    derivatives (double-where)."""
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    x2 = x * x
    return jnp.where(small, 1.0 - x2 / 6.0 + x2 * x2 / 120.0, jnp.sin(xs) / xs)


def hat(w: jax.Array) -> jax.Array:
    """Skew matrix of a 3-vector: ``hat(w) @ x == cross(w, x)``."""
    z = jnp.zeros_like(w[0])
    return jnp.array([[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]])


def rotvec_to_matrix(omega: jax.Array) -> jax.Array:
    """Rodrigues' formula, smooth at ``omega = 0``.

    Parameters
    ----------
    omega : (3,) float, rad
        Rotation vector.
    """
    theta = safe_norm(omega)
    K = hat(omega)
    half = sinc(theta / 2)
    return jnp.eye(3, dtype=omega.dtype) + sinc(theta) * K + 0.5 * half * half * (K @ K)


def quat_to_matrix(q: jax.Array) -> jax.Array:
    """Rotation matrix ``T(z)`` (3, 3, ...) of unit quaternions ``q = (w, x, y, z)`` (4, ...):
    components lead, so a trailing lane axis rides along (the lane-minor chain's frames)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product ``a * b`` of (4,) quaternions, scalar first."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return jnp.concatenate([jnp.array([aw * bw - av @ bv]), aw * bv + bw * av + jnp.cross(av, bv)])


def quat_exp(omega: jax.Array) -> jax.Array:
    """Unit quaternion of rotation vector ``omega`` (3,), smooth at zero."""
    theta = safe_norm(omega)
    return jnp.concatenate([jnp.array([jnp.cos(theta / 2)]), 0.5 * sinc(theta / 2) * omega])


def quat_retract(q: jax.Array, omega: jax.Array) -> jax.Array:
    """Apply a body-frame rotation increment ``omega`` to ``q``; result normalised, ``q0 >= 0``.

    This is how the solver keeps constraints (5) and (7) exactly: it never leaves the unit
    sphere, and every component of a unit quaternion lies in [-1, 1].
    """
    out = quat_mul(q, quat_exp(omega))
    out = out / safe_norm(out)
    return jnp.where(out[0] < 0, -out, out)


def canonical_roll(q: jax.Array, w: jax.Array, actuator_length: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The same catheter shape with its roll gauge fixed: (q (4,), w (K, 2)).

    A roll of the proximal frame by alpha about its own tangent u, with every bending vector
    turned by -alpha in its (v, n) plane, leaves the centre line unchanged (each arc bends the
    same way in the world): eq. (4) is flat along this direction, so the solver ends anywhere
    on it. The mesh's vertices, though, sit at fixed angles around each cross-section, so
    eq. (10) would depend on where it drifted. This picks the representative where the sum of
    the actuators' bending angles ``sum_k L_k w_k`` points along v (smooth wherever that sum is
    not zero; a straight catheter is left as it is).

    Parameters
    ----------
    q : (4,) float
    w : (K, 2) float, 1/mm
    actuator_length : (K,) float, mm (0 for padding slots)
    """
    total = jnp.sum(actuator_length[:, None] * w, axis=0)
    norm = safe_norm(total)
    ok = norm > 1e-9
    c = jnp.where(ok, total[0] / jnp.where(ok, norm, 1.0), 1.0)
    s = jnp.where(ok, total[1] / jnp.where(ok, norm, 1.0), 0.0)
    # the half-angle rotation about u by alpha = atan2(s, c): q_roll = normalise(1 + c, s, 0, 0)
    # (smooth, no atan2), with alpha = pi (c = -1) handled by the second branch
    h = jnp.where(c > -0.999, jnp.stack([1 + c, s]), jnp.stack([jnp.abs(s), jnp.where(s >= 0, 1.0, -1.0) * (1 - c)]))
    h = h / safe_norm(h)
    q_roll = jnp.stack([h[0], h[1], jnp.zeros_like(c), jnp.zeros_like(c)])
    q_new = quat_mul(q, q_roll)
    q_new = q_new / safe_norm(q_new)
    q_new = jnp.where(q_new[0] < 0, -q_new, q_new)
    w_new = jnp.stack([c * w[:, 0] + s * w[:, 1], -s * w[:, 0] + c * w[:, 1]], axis=-1)
    return q_new, w_new


def project_bending(w: jax.Array, kappa_max: jax.Array, amask: jax.Array) -> jax.Array:
    """Project bending vectors (K, 2) 1/mm onto ``|w| <= kappa_max`` (K,) (eq. 8); padding
    slots (``amask`` false) to 0. A trailing lane axis (K, 2, B), (K, B) rides along."""
    norm = safe_norm(w, axis=1)
    scale = jnp.minimum(1.0, kappa_max / jnp.maximum(norm, 1e-30))
    return jnp.where(amask[:, None], w * scale[:, None], 0.0)


def on_bending_rim(w: jax.Array, kappa_max: jax.Array, amask: jax.Array) -> jax.Array:
    """(K,) bool: real actuators whose bending vector w (K, 2) 1/mm lies on the rim of eq. (8)'s
    disk ``|w| <= kappa_max`` (K,), to float rounding (:func:`project_bending` puts a vector that
    left the disk exactly there). A trailing lane axis (K, 2, B), (K, B) rides along."""
    norm = safe_norm(w, axis=1)
    tol = 1e-5 if w.dtype == jnp.float32 else 1e-10
    return amask & (kappa_max > 0) & (norm >= kappa_max * (1 - tol))


def arc_transform(s: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pose after arc length ``s`` along a constant-curvature arc, in its proximal frame.

    Parameters
    ----------
    s : () float, mm
        Arc length from the arc's proximal end.
    w : (2,) float, 1/mm
        Bending vector (components along v and n); ``w = 0`` is a straight segment.

    Returns
    -------
    p : (3,) float, mm
        Position ``sin(k s)/k u + (1 - cos(k s))/k d`` with ``d = w/k``, written with sinc so it
        is exact and smooth at ``k = 0``.
    R : (3, 3) float
        Rotation of the frame: by angle ``k s`` about the binormal ``u x d``.
    """
    p = arc_position(s, w)
    zero = jnp.zeros_like(s)
    omega = s * jnp.stack([zero, -w[1], w[0]])  # s * (e1 x (0, w0, w1))
    return p, rotvec_to_matrix(omega)


def arc_position(s: jax.Array, w: jax.Array, kappa: jax.Array | None = None) -> jax.Array:
    """Position part of :func:`arc_transform` only (cheaper), (3, ...) mm.

    Components lead, so trailing axes ride along: ``s`` (...) mm, ``w`` (2, ...) 1/mm (the
    lane-minor chain, :mod:`~jaxcath.fit.lane_chain`, calls it with a lane axis last).
    ``kappa`` (...) 1/mm is ``|w|`` when the caller has it; by default ``safe_norm(w)``, which
    needs ``w`` (2,). The lane chain passes ``safe_sqrt(w[0]**2 + w[1]**2)``, written out (the
    same number without a reduction over a size-2 axis, which XLA:CPU would materialise).
    """
    kappa = safe_norm(w) if kappa is None else kappa
    theta = kappa * s
    half = sinc(theta / 2)
    lateral = 0.5 * s * s * half * half
    return jnp.stack([s * sinc(theta), lateral * w[0], lateral * w[1]])


def part_bending(w: jax.Array, part_actuator: jax.Array) -> jax.Array:
    """Bending vector of every part, (NP, 2): the actuator's ``w`` for arcs, 0 for rigid parts."""
    idx = jnp.clip(part_actuator, 0, w.shape[0] - 1)
    return jnp.where((part_actuator >= 0)[:, None], w[idx], 0.0)


def chain_frames(
    R0: jax.Array, t0: jax.Array, part_length: jax.Array, part_w: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Frames at the proximal end of every part.

    Parameters
    ----------
    R0 : (3, 3) float
        Proximal frame (columns u0, v0, n0) in world coordinates.
    t0 : (3,) float, mm
        Proximal end in world coordinates.
    part_length : (NP,) float, mm
    part_w : (NP, 2) float, 1/mm

    Returns
    -------
    Rs : (NP, 3, 3) float
    ts : (NP, 3) float, mm
    """

    def step(carry, xs):
        R, t = carry
        length, w = xs
        p, dR = arc_transform(length, w)
        return (R @ dR, t + R @ p), (R, t)

    _, (Rs, ts) = jax.lax.scan(step, (R0, t0), (part_length, part_w), unroll=True)
    return Rs, ts


def chain_points(
    q: jax.Array,
    origin: jax.Array,
    w: jax.Array,
    part_length: jax.Array,
    part_actuator: jax.Array,
    sample_part: jax.Array,
    sample_s: jax.Array,
    radial: jax.Array | None = None,
) -> jax.Array:
    """World coordinates of points on (or around) the catheter centre line.

    Parameters
    ----------
    q : (4,) float
        Unit quaternion of the proximal frame.
    origin : (3,) float, mm
        Proximal end (the aorta centre-line point ``q_j``).
    w : (K,) + (2,) float, 1/mm
        Actuator bending vectors, proximal to distal.
    part_length : (NP,) float, mm
    part_actuator : (NP,) int
        Actuator slot of each part, -1 for rigid parts.
    sample_part : (S,) int
    sample_s : (S,) float, mm
        Part and arc length within the part of each point.
    radial : (S, 2) float, mm, optional
        Offset of each point in its cross-section, along (v, n): mesh vertices.

    Returns
    -------
    (S, 3) float, mm
    """
    pw = part_bending(w, part_actuator)
    Rs, ts = chain_frames(quat_to_matrix(q), origin, part_length, pw)

    # one-hot selection instead of gathers: much faster under vmap on XLA:CPU
    parts = jnp.arange(part_length.shape[0], dtype=sample_part.dtype)
    onehot = (sample_part[:, None] == parts[None, :]).astype(sample_s.dtype)
    w_s = onehot @ pw
    t_s = onehot @ ts
    R_s = jnp.einsum("sk,kij->sij", onehot, Rs)
    if radial is None:
        local = jax.vmap(arc_position)(sample_s, w_s)
    else:

        def one(s, w, off):
            p, R = arc_transform(s, w)
            return p + R[:, 1] * off[0] + R[:, 2] * off[1]

        local = jax.vmap(one)(sample_s, w_s, radial)
    return t_s + jnp.einsum("sij,sj->si", R_s, local)


def chain_poses(
    q: jax.Array,
    origin: jax.Array,
    w: jax.Array,
    part_length: jax.Array,
    part_actuator: jax.Array,
    sample_part: jax.Array,
    sample_s: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Positions (S, 3) mm and frames (S, 3, 3) (columns u, v, n) at centre-line samples."""
    pw = part_bending(w, part_actuator)
    Rs, ts = chain_frames(quat_to_matrix(q), origin, part_length, pw)
    p, R = jax.vmap(arc_transform)(sample_s, pw[sample_part])
    Rp = Rs[sample_part]
    return ts[sample_part] + jnp.einsum("sij,sj->si", Rp, p), jnp.einsum("sij,sjk->sik", Rp, R)


# ----------------------------------------------------------------------------- host helpers


def w_to_radius_eta(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bending vectors (..., K, 2) to radius (inf when straight, mm) and eta in our convention."""
    w = np.asarray(w, float)
    kappa = np.hypot(w[..., 0], w[..., 1])
    with np.errstate(divide="ignore"):
        radius = np.where(kappa > 1e-12, 1.0 / np.maximum(kappa, 1e-300), np.inf)
    return radius, np.arctan2(w[..., 1], w[..., 0])


def paper_eta(w: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Bending-plane angles in the paper's convention, (..., K) rad in (-pi, pi].

    The paper twists the frame by each actuator's eta (the angle between v_{k-1} and v_k about
    u_k); our frames are parallel-transported, so ``eta_k = psi_k - psi_{k-1}`` where psi are
    the angles of the bending vectors in the transported frame. Padding slots are NaN.
    """
    _, psi = w_to_radius_eta(w)
    prev = np.concatenate([np.zeros_like(psi[..., :1]), psi[..., :-1]], axis=-1)
    eta = np.angle(np.exp(1j * (psi - prev)))
    eta = np.where(eta <= -np.pi, np.pi, eta)
    return np.where(mask, eta, np.nan)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) (scalar first, ``q0 >= 0``) of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, float)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))
