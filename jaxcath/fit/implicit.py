"""Gradients of a fitted problem through its solution, by implicit differentiation.

Each fitted problem is the solution ``x*(theta)`` of eq. (4) under (5)-(9) for the problem's
geometry ``theta`` (the design rows: part lengths, sample positions, ``kappa_max``; the aorta
window). Back-propagating through the solver's fixed iterations would differentiate the method,
not the answer, and costs memory per iteration; instead, at the solution the reduced gradient
vanishes, ``g(z*, theta) = grad_z F(z*, theta) = 0``, so

    dz*/dtheta = -H^+ (d g / d theta),   H = grad_z^2 F (z*, theta),

in the *reduced* coordinates ``z`` of the solution's manifold (optimistix's implicit adjoint,
written for one small problem):

* the rotation: a body-frame increment ``omega`` (3), retracted onto the unit quaternions, so
  (5) and (7) hold along every direction;
* each actuator's bending vector: free (2) where ``|w| < kappa_max``; where the bound of eq. (8)
  is active, only its angle moves and its magnitude follows ``kappa_max(theta)`` (1, the other
  slot frozen); a padding slot is frozen;
* eq. (6) as the solver's augmented-Lagrangian penalty at ``lam = 0`` (exact while inactive).

The correspondences (eq. 3's nearest segments) are frozen at the solution: they are piecewise
constant, so the derivative is that of the smooth piece the solution sits on. ``H^+`` is a
pseudo-inverse over the eigenvalues above ``1e-9`` of the largest: a flat direction (a straight
catheter's roll about its own axis) gets no motion, which is the minimum-norm answer.

:func:`implicit_solution` wraps this in ``jax.custom_jvp``: its primal output is the solution it
is given (the sweep's), its tangent the implicit one, so ``jax.jvp``/``jax.jacfwd`` (and
``jax.grad``, by JAX's transposition of the linear tangent) of anything computed from it work,
under ``vmap`` and ``jit``. One problem here; callers ``vmap``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from ..catheter.kinematics import quat_retract, quat_to_matrix
from .objective import correspondences, curve_residuals
from .problem import Problem
from .reference import problem_points

__all__ = ["reduced_objective", "reduced_coordinates", "implicit_solution"]

#: A bending vector this close to its bound (relative) counts as on it (the solver projects
#: onto the bound exactly, so active ones sit there to round-off).
_ACTIVE_REL = 1e-6
#: Eigenvalues of H below this fraction of the largest are treated as flat directions.
_EIG_REL = 1e-9


def _active(pb: Problem, w_star: jax.Array) -> jax.Array:
    """(K,) bool: actuators whose bending vector sits on its bound ``|w| = kappa_max``."""
    norm = jnp.sqrt(jnp.sum(w_star * w_star, axis=-1))
    return pb.amask & (norm >= pb.kappa_max * (1.0 - _ACTIVE_REL)) & (pb.kappa_max > 0)


def reduced_coordinates(pb: Problem, q_star: jax.Array, w_star: jax.Array, z: jax.Array):
    """The solution's manifold: rotation and bending vectors (q (4,), w (K, 2)) at reduced
    coordinates z (3 + 2K,), z = 0 giving the solution itself (with ``kappa_max`` from ``pb``)."""
    K = w_star.shape[0]
    q = quat_retract(q_star, z[:3])
    u = z[3:].reshape(K, 2)
    active = _active(pb, w_star)
    eta = jnp.arctan2(w_star[:, 1], w_star[:, 0]) + u[:, 0]
    on_bound = pb.kappa_max[:, None] * jnp.stack([jnp.cos(eta), jnp.sin(eta)], axis=-1)
    w = jnp.where(active[:, None], on_bound, w_star + u)
    return q, jnp.where(pb.amask[:, None], w, 0.0)


def reduced_objective(pb: Problem, q_star, w_star, corr, z, rho, segment: bool) -> jax.Array:
    """The solver's objective (eq. 4 as residuals, plus eq. (6)'s penalty at ``lam = 0``) at
    reduced coordinates z, the correspondences ``corr`` frozen; frozen slots of z (the radial
    slot of an actuator on its bound, a padding slot) add ``z^2 / 2`` so H stays regular there
    and their tangent is 0."""
    K = w_star.shape[0]
    q, w = reduced_coordinates(pb, q_star, w_star, z)
    p = problem_points(pb, q, w)
    r1 = curve_residuals(p, pb.pmask, pb.window, pb.qmask, corr[0], segment)
    r2 = curve_residuals(pb.window, pb.qmask, p, pb.pmask, corr[1], segment)
    cval = quat_to_matrix(q)[:, 0] @ pb.direction
    pen = 0.5 * rho * jnp.maximum(0.0, -cval) ** 2
    u = z[3:].reshape(K, 2)
    active = _active(pb, w_star)
    frozen = jnp.stack([~pb.amask, ~pb.amask | active], axis=-1)
    return jnp.sum(r1 * r1) + jnp.sum(r2 * r2) + pen + 0.5 * jnp.sum(jnp.where(frozen, u * u, 0.0))


def _pinv_solve(H: jax.Array, b: jax.Array) -> jax.Array:
    """Minimum-norm solution of the symmetric system H x = b (eigenvalues below
    ``_EIG_REL`` of the largest dropped)."""
    Hs = 0.5 * (H + H.T)
    lam, V = jnp.linalg.eigh(Hs)
    keep = jnp.abs(lam) > _EIG_REL * jnp.max(jnp.abs(lam))
    inv = jnp.where(keep, 1.0 / jnp.where(keep, lam, 1.0), 0.0)
    return V @ (inv * (V.T @ b))


@partial(jax.custom_jvp, nondiff_argnums=(3, 4))
def implicit_solution(pb: Problem, q_star: jax.Array, w_star: jax.Array, rho: float, segment: bool):
    """The fit of problem ``pb`` as a differentiable function of ``pb``'s geometry.

    Parameters
    ----------
    pb : Problem
        One problem (float fields differentiable: part lengths, sample positions,
        ``kappa_max``, origin, direction, window; the rest is topology).
    q_star : (4,) float
        The solver's rotation for ``pb`` (a unit quaternion).
    w_star : (K, 2) float, 1/mm
        Its bending vectors.
    rho : float
        The penalty weight of eq. (6) (``fit.rho``).
    segment : bool
        Point-to-segment correspondences (``fit.distance``), as in the solver.

    Returns
    -------
    q : (4,) float, w : (K, 2) float
        ``q_star`` and ``w_star`` themselves; their tangents are ``dx*/dtheta`` of the
        solution (the inputs' own tangents are ignored: the answer depends on the geometry,
        not on the guess it was computed from).
    """
    return q_star, w_star


@implicit_solution.defjvp
def _implicit_jvp(rho, segment, primals, tangents):
    pb, q_star, w_star = primals
    pb_dot = tangents[0]
    q_star = jax.lax.stop_gradient(q_star)
    w_star = jax.lax.stop_gradient(w_star)
    p = problem_points(pb, q_star, w_star)
    corr = correspondences(p, pb.pmask, pb.window, pb.qmask, segment)
    nz = 3 + 2 * w_star.shape[0]
    z0 = jnp.zeros(nz, w_star.dtype)
    # only the float leaves (geometry) carry tangents; integer and boolean ones are topology
    leaves, tree = jax.tree_util.tree_flatten(pb)
    floats = [i for i, x in enumerate(leaves) if jnp.issubdtype(x.dtype, jnp.floating)]

    def with_floats(fl):
        fields = list(leaves)
        for i, x in zip(floats, fl):
            fields[i] = x
        return jax.tree_util.tree_unflatten(tree, fields)

    fl0 = [leaves[i] for i in floats]
    dots = jax.tree_util.tree_leaves(pb_dot)
    fl_dot = [dots[i] for i in floats]

    def grad_z(z, fl):
        return jax.grad(reduced_objective, argnums=4)(with_floats(fl), q_star, w_star, corr, z, rho, segment)

    H = jax.jacfwd(grad_z, argnums=0)(z0, fl0)
    _, b = jax.jvp(lambda fl: grad_z(z0, fl), (fl0,), (fl_dot,))
    z_dot = -_pinv_solve(H, b)
    _, (q_dot, w_dot) = jax.jvp(
        lambda z, fl: reduced_coordinates(with_floats(fl), q_star, w_star, z), (z0, fl0), (z_dot, fl_dot)
    )
    return (q_star, w_star), (q_dot, w_dot)
