"""The fit of eq. (4) under constraints (5)-(9), one problem at a time: the reference kernel.

A lane is one (configuration, aorta position, initial guess). Each lane runs the same fixed
number of iterations of a projected Levenberg-Marquardt method inside a few augmented-
Lagrangian rounds, then a few polish steps on eq. (4) point-to-point as written, so a whole
chunk of lanes is one compiled program:

* (5) and (7): the rotation is a unit quaternion updated through the exponential map
  (:func:`~jaxcath.catheter.kinematics.quat_retract`), so it never leaves the unit sphere;
* (8) and (9): each actuator's bending vector ``w = (cos eta, sin eta) / R`` is projected onto
  the disk ``|w| <= 1 / R_min`` after every step; eta is its angle, so (9) holds by
  construction;
* (6): ``T(z) u0 . (q_{j+1} - q_j) >= 0`` through an augmented-Lagrangian term (multiplier
  ``lam``, penalty ``rho``), updated between rounds.

Why our own solver: library solvers under ``vmap`` run a ``while_loop`` until the slowest lane
finishes and carry general-purpose machinery that costs about 10x here; jaxopt is no longer
maintained. A fixed-iteration LM with per-lane accept/reject is small, tested, and batches
perfectly. Solvers return results, not exceptions: every lane gets a status code.

Two implementations of the same method: :func:`solve_problem` here is the readable
per-problem kernel (``vmap`` it), and the reference in the tests; the sweep runs
:func:`~jaxcath.fit.lanes.solve_lanes`, the same arithmetic with the lane axis last, which
XLA:CPU runs about 3x faster (``benchmarks/lane_profile.py``). Tests hold them equal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..catheter.kinematics import chain_points, hat, project_bending, quat_retract, quat_to_matrix
from .lanes import penalty
from .objective import (
    closest_on_segment,
    correspondences,
    curve_residuals,
    half_mean_weights,
    point_residual,
    point_to_point_objective,
)
from .problem import Problem
from .solution import FitOptions, LaneResult, SolverState, status_code

__all__ = ["problem_points", "residuals_and_jacobian", "solve_problem"]


def problem_points(pb: Problem, q: jax.Array, w: jax.Array) -> jax.Array:
    """Catheter centre line (P, 3) of a problem's parameters."""
    return chain_points(q, pb.origin, w, pb.part_length, pb.part_actuator, pb.sample_part, pb.sample_s)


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
        x = chain_points(
            ident,
            jnp.zeros(3, w.dtype),
            wf.reshape(K, 2),
            pb.part_length,
            pb.part_actuator,
            pb.sample_part,
            pb.sample_s,
        )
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


def solve_problem(pb: Problem, q0: jax.Array, w0: jax.Array, opts: FitOptions, iterations, rounds) -> LaneResult:
    """Solve one problem from one initial guess (the per-lane kernel; ``vmap`` it).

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
    """
    K = w0.shape[0]
    nd = 3 + 2 * K
    dtype = w0.dtype
    rho = jnp.asarray(opts.rho, dtype)
    seg = opts.segment
    w0 = project_bending(w0, pb.kappa_max, pb.amask)

    def cost_at(q, w, lam, seg=seg):
        p = problem_points(pb, q, w)
        corr = problem_correspondences(pb, p, seg)
        r, _, _ = problem_residuals(pb, q, w, corr, lam, rho, seg)
        return corr, jnp.sum(r * r)

    def body(_, st: SolverState, seg=seg) -> SolverState:
        r, J = residuals_and_jacobian(pb, st.q, st.w, st.corr, st.lam, rho, seg)
        H = J.T @ J
        g = J.T @ r
        dg = jnp.diag(H)
        floor = 1e-6 * jnp.max(dg) + 1e-12
        A = H + st.mu * jnp.diag(dg + floor) + floor * jnp.eye(nd, dtype=dtype)
        delta = jnp.linalg.solve(A, -g)
        # Gauss-Newton predicted decrease of this step, relative: small means stationary
        pred = -(g @ delta + 0.5 * delta @ (H @ delta)) / jnp.maximum(st.cost, 1e-12)
        q_new = quat_retract(st.q, delta[:3])
        w_new = project_bending(st.w + delta[3:].reshape(K, 2), pb.kappa_max, pb.amask)
        corr_new, cost_new = cost_at(q_new, w_new, st.lam, seg)
        ok = jnp.isfinite(cost_new) & (cost_new < st.cost) & jnp.all(jnp.isfinite(delta))
        pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(ok, x, y), a, b)
        q, w, corr, cost = pick((q_new, w_new, corr_new, cost_new), (st.q, st.w, st.corr, st.cost))
        mu = jnp.where(ok, jnp.maximum(st.mu / 3, 1e-9), jnp.minimum(st.mu * 4, 1e9))
        return st._replace(
            q=q, w=w, corr=corr, cost=cost, mu=mu, pred=pred, accepted=st.accepted + ok.astype(jnp.int32)
        )

    def outer(_, st: SolverState) -> SolverState:
        st = jax.lax.fori_loop(0, iterations, body, st)
        cval = quat_to_matrix(st.q)[:, 0] @ pb.direction
        lam_new = jnp.maximum(0.0, st.lam - rho * cval)
        # only eq. (6)'s term depends on the multiplier: update it rather than re-evaluate
        return st._replace(cost=st.cost + penalty(cval, lam_new, rho) - penalty(cval, st.lam, rho), lam=lam_new)

    lam = jnp.zeros((), dtype)
    corr, cost = cost_at(q0, w0, lam)
    st = SolverState(
        q0, w0, corr, cost, jnp.asarray(opts.damping, dtype), lam, jnp.asarray(jnp.inf, dtype), jnp.zeros((), jnp.int32)
    )
    st = jax.lax.fori_loop(0, rounds, outer, st)
    polish = opts.polish_iterations and seg
    if polish:
        # a few steps on eq. (4) point-to-point as written (nearest vertices), from the
        # point-to-segment optimum: the objective the paper (and SLSQP) minimises; the
        # segment correspondences and cost stay those before the polish
        pcorr, pcost = cost_at(st.q, st.w, st.lam, False)
        after = jax.lax.fori_loop(
            0, opts.polish_iterations, lambda i, s_: body(i, s_, False), st._replace(corr=pcorr, cost=pcost)
        )
        st = after._replace(corr=st.corr, cost=st.cost)

    r, p, cval = problem_residuals(pb, st.q, st.w, st.corr, jnp.zeros((), dtype), rho, seg)
    F_point = point_to_point_objective(p, pb.pmask, pb.window, pb.qmask)
    # the solver's objective at lam = 0: after the polish it is eq. (4) point-to-point itself
    F = F_point + penalty(cval, jnp.zeros((), dtype), rho) if polish else jnp.sum(r * r)
    finite = jnp.isfinite(F) & jnp.all(jnp.isfinite(st.q)) & jnp.all(jnp.isfinite(st.w))
    status = status_code(finite, cval, st.pred, st.cost, st.mu, opts)
    return LaneResult(st.q, st.w, F_point, F, cval, status, st.accepted)
