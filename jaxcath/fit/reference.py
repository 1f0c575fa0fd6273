"""The per-problem layout: :func:`~jaxcath.fit.loop.solve` for one problem, the readable reference.

:func:`solve_problem` runs the method of :mod:`~jaxcath.fit.loop` (projected Levenberg-Marquardt
in augmented-Lagrangian rounds, then the point-to-point polish; see there for how it keeps
constraints (5)-(9)) over :func:`problem_ops`: one problem, no lane axis (``vmap`` it). Its
model is written the plain way, residuals and their Jacobian J (:func:`residuals_and_jacobian`)
and ``J^T J`` from them, so it is the reference in the tests for the lane-minor layout
(:mod:`~jaxcath.fit.lanes`, the same loop with the lane axis last, which XLA:CPU runs about
3x faster: ``benchmarks/lane_profile.py``; what the sweep runs). Tests hold them equal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..catheter.kinematics import chain_points, hat, on_bending_rim, project_bending, quat_retract, quat_to_matrix
from .loop import SolverOps, solve
from .objective import (
    closest_on_segment,
    correspondences,
    curve_residuals,
    half_mean_weights,
    point_residual,
    point_to_point_objective,
)
from .problem import Problem
from .solution import FitOptions, LaneResult

__all__ = ["problem_ops", "problem_points", "residuals_and_jacobian", "solve_problem"]


def problem_points(pb: Problem, q: jax.Array, w: jax.Array) -> jax.Array:
    """Catheter centre line (P, 3) of a problem's parameters."""
    return chain_points(q, pb.origin, w, *pb.chain)


def problem_correspondences(pb: Problem, p: jax.Array, segment: bool):
    return correspondences(p, pb.pmask, pb.window, pb.qmask, segment)


def problem_residuals(pb: Problem, q, w, corr, lam, rho, segment: bool):
    p = problem_points(pb, q, w)
    r1 = curve_residuals(p, pb.pmask, pb.window, pb.qmask, corr[0], segment)
    r2 = curve_residuals(pb.window, pb.qmask, p, pb.pmask, corr[1], segment)
    cval = quat_to_matrix(q)[:, 0] @ pb.direction
    r3 = jnp.sqrt(rho / 2) * jnp.maximum(0.0, lam / rho - cval)
    return jnp.concatenate([r1.ravel(), r2.ravel(), r3[None]]), p, cval


def residuals_and_jacobian(pb: Problem, q, w, corr, lam, rho, segment: bool):
    """Residuals r (3P + 3T + 1,) at (q, w) and their Jacobian J (.., 3 + 2K) with respect to
    the step (body rotation increment, bending-vector increment), by the chain rule.

    Equal to ``jacfwd`` of :func:`problem_residuals` through :func:`~jaxcath.catheter.kinematics.quat_retract`
    (tested), but cheaper: the rotation's Jacobian is analytic (``dp/domega = -R hat(x)``),
    forward mode runs only over the bending vectors of the catheter in its own frame, and each
    residual is differentiated with respect to the one or two points it depends on.
    """
    K = w.shape[0]
    ident = jnp.array([1.0, 0.0, 0.0, 0.0], w.dtype)

    def local(wf):
        x = chain_points(ident, jnp.zeros(3, w.dtype), wf.reshape(K, 2), *pb.chain)
        return x, x

    Jx, x = jax.jacfwd(local, has_aux=True)(w.ravel())  # (P, 3, 2K), (P, 3)
    R = quat_to_matrix(q)
    p = pb.origin + x @ R.T
    Jrot = -jnp.einsum("ij,pjk->pik", R, jax.vmap(hat)(x))
    Jp = jnp.concatenate([Jrot, jnp.einsum("ij,pjk->pik", R, Jx)], axis=-1)  # (P, 3, nd)

    def one1(pi, g):
        return point_residual(pi, pb.window, pb.qmask, g, segment)

    wp = half_mean_weights(pb.pmask, w.dtype)
    r1 = jax.vmap(one1)(p, corr[0]) * wp[:, None]
    M1 = jax.vmap(jax.jacfwd(one1))(p, corr[0]) * wp[:, None, None]
    J1 = jnp.einsum("pij,pjk->pik", M1, Jp)

    h = corr[1]
    last = p.shape[0] - 1
    h1 = jnp.minimum(h + 1, last)
    hb = jnp.where(pb.pmask[h1], h1, h) if segment else h

    def one2(ql, pa, pbb):
        return ql - closest_on_segment(ql, pa, pbb) if segment else ql - pa

    wq = half_mean_weights(pb.qmask, w.dtype)
    r2 = jax.vmap(one2)(pb.window, p[h], p[hb]) * wq[:, None]
    A, B = jax.vmap(jax.jacfwd(one2, argnums=(1, 2)))(pb.window, p[h], p[hb])
    J2 = (jnp.einsum("tij,tjk->tik", A, Jp[h]) + jnp.einsum("tij,tjk->tik", B, Jp[hb])) * wq[:, None, None]

    def r3f(om):
        c = quat_to_matrix(quat_retract(q, om))[:, 0] @ pb.direction
        return jnp.sqrt(rho / 2) * jnp.maximum(0.0, lam / rho - c)

    r3, j3 = jax.value_and_grad(r3f)(jnp.zeros(3, w.dtype))
    J3 = jnp.concatenate([j3, jnp.zeros(2 * K, w.dtype)])[None]
    r = jnp.concatenate([r1.ravel(), r2.ravel(), r3[None]])
    J = jnp.concatenate([J1.reshape(-1, J1.shape[-1]), J2.reshape(-1, J2.shape[-1]), J3])
    return r, J


def by_mode(f, segment):
    """``f(segment)`` for a static mode (bool); for a traced () bool (the loop's rounds and
    polish share one step) both modes, selected: the plain way, for the reference."""
    if isinstance(segment, bool):
        return f(segment)
    return jax.tree_util.tree_map(lambda x, y: jnp.where(segment, x, y), f(True), f(False))


def problem_ops(pb: Problem) -> SolverOps:
    """The per-problem layout's :class:`~jaxcath.fit.loop.SolverOps` (no lane axis, ``L = ()``)."""

    def normal_equations(q, w, corr, lam, rho, seg):
        def one(s):
            r, J = residuals_and_jacobian(pb, q, w, corr, lam, rho, s)
            return J.T @ J, J.T @ r

        return by_mode(one, seg)

    def cost(q, w, corr, lam, rho, seg):
        def one(s):
            r, _, _ = problem_residuals(pb, q, w, corr, lam, rho, s)
            return jnp.sum(r * r)

        return by_mode(one, seg)

    def trial(q, w, lam, rho, seg):
        p = problem_points(pb, q, w)
        corr = by_mode(lambda s: problem_correspondences(pb, p, s), seg)
        return corr, cost(q, w, corr, lam, rho, seg)

    return SolverOps(
        normal_equations=normal_equations,
        solve=jnp.linalg.solve,
        rotate=quat_retract,
        project=lambda w: project_bending(w, pb.kappa_max, pb.amask),
        on_rim=lambda w: on_bending_rim(w, pb.kappa_max, pb.amask),
        trial=trial,
        cost=cost,
        constraint=lambda q: quat_to_matrix(q)[:, 0] @ pb.direction,
        nearest=lambda q, w, corr: problem_correspondences(pb, problem_points(pb, q, w), False),
        point_objective=lambda q, w: point_to_point_objective(problem_points(pb, q, w), pb.pmask, pb.window, pb.qmask),
    )


def solve_problem(
    pb: Problem, q0: jax.Array, w0: jax.Array, opts: FitOptions, iterations, rounds, polish=None, lam0=None
) -> LaneResult:
    """Solve one problem from one initial guess (the per-problem kernel; ``vmap`` it):
    :func:`~jaxcath.fit.loop.solve` over :func:`problem_ops`.

    Parameters
    ----------
    pb : Problem
    q0 : (4,) float
        Initial unit quaternion.
    w0 : (K, 2) float, 1/mm
        Initial bending vectors.
    opts : FitOptions
    iterations : int or () int array
        LM steps per augmented-Lagrangian round (may be traced).
    rounds : int or () int array
        Augmented-Lagrangian rounds (may be traced).
    polish : int or () int array, optional
        Point-to-point polish steps (default ``opts.polish_iterations``; may be traced).
    lam0 : () float, optional
        Eq. (6)'s initial multiplier (default 0).
    """
    return solve(problem_ops(pb), q0, w0, opts, iterations, rounds, polish, lam0)
