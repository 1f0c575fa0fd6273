"""The solver's method, written once: rounds, steps, polish and status over a layout's :class:`SolverOps`.

The fit of eq. (4) under constraints (5)-(9) is a projected Levenberg-Marquardt method inside
a few augmented-Lagrangian rounds, then a few polish steps on eq. (4) point-to-point as
written. Every lane runs the same fixed number of iterations, so a whole chunk of lanes is one
compiled program:

* (5) and (7): the rotation is a unit quaternion updated through the exponential map
  (:func:`~jaxcath.catheter.kinematics.quat_retract`), so it never leaves the unit sphere;
* (8) and (9): each actuator's bending vector ``w = (cos eta, sin eta) / R`` is projected onto
  the disk ``|w| <= 1 / R_min`` after every step; eta is its angle, so (9) holds by
  construction. An actuator on the rim whose gradient, or whose free step, points outwards is
  in the active set: the step is solved in the tangent space of the rim (its radial component
  removed from the system, :func:`active_set_system`), so the predicted decrease of the step
  taken, and with it the convergence test, is right (clipping an outward step, as before, left
  the test measuring a decrease the projection then removed: on-bound fits never converged);
* (6): ``T(z) u0 . (q_{j+1} - q_j) >= 0`` through an augmented-Lagrangian term (multiplier
  ``lam``, penalty ``rho``), updated between rounds.

Why our own solver: library solvers under ``vmap`` run a ``while_loop`` until the slowest lane
finishes and carry general-purpose machinery that costs about 10x here; jaxopt is no longer
maintained. A fixed-iteration LM with per-lane accept/reject is small, tested, and batches
perfectly. Solvers return results, not exceptions: every lane gets a status code.

:func:`solve` is the method; what depends on how the problems are stored is a small set of
functions, :class:`SolverOps`: the model (normal equations, trial cost, correspondences,
eq. (6)'s constraint), the linear solve and the retraction. Two layouts implement them:
:func:`~jaxcath.fit.reference.problem_ops` (one problem, no lane axis; ``vmap`` it: the
readable reference) and :func:`~jaxcath.fit.lanes.lane_ops` (B problems, the lane axis last:
what the sweep runs). Every array of the loop is ``(..., *L)`` with ``L`` the layout's lane
axes, ``()`` or ``(B,)``, so the loop's own arithmetic (damping, predicted decrease,
accept/reject, multiplier update) is elementwise or reduces over the leading axes only, and
is the same code for both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..catheter.kinematics import safe_norm
from .solution import FitOptions, LaneResult, SolverState, is_converged, status_code

__all__ = ["SolverOps", "active_set_system", "radial", "penalty", "solve"]


class SolverOps(NamedTuple):
    """What :func:`solve` needs from a layout: functions of one layout's arrays.

    Shapes are a layout's: ``L`` is ``()`` for one problem (:mod:`~jaxcath.fit.reference`) or
    ``(B,)`` for B lanes, last (:mod:`~jaxcath.fit.lanes`). ``nd = 3 + 2K`` step components:
    the body rotation increment (rad), then the bending vectors ``w.reshape(2K)`` (1/mm).
    ``corr`` is the layout's frozen correspondences (a tuple of int arrays); ``lam`` (*L) is
    eq. (6)'s multiplier, ``rho`` () its penalty, ``segment`` the distance (point-to-segment,
    else nearest vertex): a static bool, or in the step a traced () bool (rounds and polish
    share it); with either, ``corr`` keeps one structure.

    Attributes
    ----------
    normal_equations : (q (4, *L), w (K, 2, *L), corr, lam, rho, segment) -> (H, g)
        Gauss-Newton normal equations ``J^T J`` (nd, nd, *L) and ``J^T r`` (nd, *L), mm^2,
        of the residuals of eq. (4) with frozen correspondences and of eq. (6)'s term.
    solve : (A (nd, nd, *L), b (nd, *L)) -> x (nd, *L)
        Solution of the damped symmetric positive definite system; NaN where it fails (the
        step is then rejected, no exception).
    rotate : (q (4, *L), omega (3, *L)) -> q (4, *L)
        The body-frame rotation increment applied to unit quaternions (eqs. 5, 7).
    project : w (K, 2, *L) -> w (K, 2, *L)
        Projection onto ``|w_k| <= kappa_max_k`` (eq. 8), padding slots to 0.
    on_rim : w (K, 2, *L) -> (K, *L) bool
        Real actuators on the rim of eq. (8)'s disk (``|w_k| >= kappa_max_k`` to rounding).
    trial : (q, w, lam, rho, segment) -> (corr, cost (*L))
        Correspondences at (q, w) and the solver's objective with them, mm^2: what a step is
        accepted on.
    cost : (q, w, corr, lam, rho, segment) -> cost (*L)
        The solver's objective with the given correspondences, mm^2.
    constraint : q (4, *L) -> c (*L)
        Eq. (6)'s value ``T(z) u0 . d``.
    nearest : (q, w, corr) -> corr
        Nearest-vertex correspondences at (q, w), where ``corr`` are :attr:`trial`'s at the
        same point: the point-to-point polish starts from them.
    point_objective : (q, w) -> F (*L)
        Eq. (4) point-to-point as written, mm^2.
    """

    normal_equations: Callable[..., tuple[jax.Array, jax.Array]]
    solve: Callable[[jax.Array, jax.Array], jax.Array]
    rotate: Callable[[jax.Array, jax.Array], jax.Array]
    project: Callable[[jax.Array], jax.Array]
    on_rim: Callable[[jax.Array], jax.Array]
    trial: Callable[..., tuple[Any, jax.Array]]
    cost: Callable[..., jax.Array]
    constraint: Callable[[jax.Array], jax.Array]
    nearest: Callable[..., Any]
    point_objective: Callable[[jax.Array, jax.Array], jax.Array]


def penalty(cval: jax.Array, lam: jax.Array, rho: jax.Array) -> jax.Array:
    """Eq. (6)'s augmented-Lagrangian term of the cost (any shape, elementwise), mm^2."""
    return 0.5 * rho * jnp.maximum(0.0, lam / rho - cval) ** 2


def radial(x: jax.Array, w: jax.Array) -> jax.Array:
    """(K, *L): the radial part ``x_k . w_k`` of each actuator's block of a step-space vector x
    (nd, *L) (a gradient, a step), against its bending vector w (K, 2, *L); > 0 points out of
    eq. (8)'s disk."""
    K = w.shape[0]
    return jnp.stack([jnp.sum(x[3 + 2 * k : 5 + 2 * k] * w[k], axis=0) for k in range(K)])


def _where_lanes(mask: jax.Array, a, b):
    """Per lane, pytree ``a`` where ``mask`` (*L) else ``b``: every leaf is (..., *L), lanes
    last, so the mask broadcasts against each as it is."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask, x, y), a, b)


def active_set_system(A: jax.Array, g: jax.Array, w: jax.Array, active: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The damped system restricted to the tangent space of eq. (8)'s active bounds.

    For each active actuator k (on the rim of its disk, where a step would leave it), with
    ``v`` its unit radial direction in the step's coordinates, the system becomes
    ``P A P + a v v^T + c t t^T`` and ``P g`` (``P = I - v v^T``, ``a`` the largest diagonal
    entry, to keep the scale; ``t`` the rim's tangent and ``c = -g_v / |w_k|`` the curvature the
    rim adds along it): block-diagonal in (v, v-perp), so the step has no radial component, and
    it is Newton's step on the circle (the Riemannian Hessian's extra term ``c``), whose
    predicted decrease is that of the step the projection back onto the rim keeps. The radial
    directions of different actuators are orthogonal, so applying them one after another is
    the joint projection.

    Parameters
    ----------
    A : (nd, nd, *L) float
        Damped normal matrix (``nd = 3 + 2K``).
    g : (nd, *L) float
        Gradient ``J^T r``.
    w : (K, 2, *L) float, 1/mm
        Current bending vectors (inside or on the disk).
    active : (K, *L) bool
        The active actuators (:func:`solve` picks them: on the rim, and the gradient or the
        free step pointing outwards).

    Returns
    -------
    A : (nd, nd, *L) float
    g : (nd, *L) float
    """
    K = w.shape[0]
    scale = jnp.max(jnp.diagonal(A, axis1=0, axis2=1).T, axis=0)
    norm = safe_norm(w, axis=1)  # (K, *L); gradient-safe at w = 0 (padding slots, straight arcs)
    for k in range(K):  # K is static and small
        u = jnp.where(active[k], 1.0, 0.0) * w[k] / jnp.maximum(norm[k], 1e-30)  # (2, *L)
        v = jnp.zeros_like(g).at[3 + 2 * k : 5 + 2 * k].set(u)  # (nd, *L); zero where inactive
        t = jnp.zeros_like(g).at[3 + 2 * k].set(-u[1]).at[4 + 2 * k].set(u[0])  # the rim's tangent
        gv = jnp.sum(v * g, axis=0)  # < 0 where active: the gradient's outward pull
        Av = jnp.sum(A * v[None], axis=1)  # (nd, *L), A symmetric
        vAv = jnp.sum(v * Av, axis=0)
        A = A - v[:, None] * Av[None] - Av[:, None] * v[None] + (vAv + scale) * v[:, None] * v[None]
        # the rim's curvature: moving s along the circle of radius |w| pulls w in by s^2/(2|w|),
        # against the gradient's outward pull, so f changes by -g_v s^2 / (2|w|) besides the
        # model's; with it the step is Newton's on the circle, not a tangent step to be clipped
        curv = jnp.maximum(0.0, -gv) / jnp.maximum(norm[k], 1e-30)
        A = A + curv * t[:, None] * t[None]
        g = g - v * gv
    return A, g


def solve(
    ops: SolverOps, q0: jax.Array, w0: jax.Array, opts: FitOptions, iterations, rounds, polish=None, lam0=None
) -> LaneResult:
    """Run the method from one initial guess per problem of ``ops``' layout.

    Parameters
    ----------
    ops : SolverOps
        The layout's functions, bound to its problems.
    q0 : (4, *L) float
        Initial unit quaternions.
    w0 : (K, 2, *L) float, 1/mm
        Initial bending vectors (projected onto eq. (8) first).
    opts : FitOptions
    iterations : int or () int array
        LM steps per augmented-Lagrangian round; may be traced (one program serves the first
        pass and the cheaper neighbour passes).
    rounds : int or () int array
        Augmented-Lagrangian rounds; may be traced.
    polish : int or () int array, optional
        Point-to-point polish steps (default ``opts.polish_iterations``); may be traced. Only
        with ``opts.polish_iterations > 0`` and the segment distance is there a polish at all
        (static: whether the program has one); 0 runs none.
    lam0 : (*L) float, optional
        Eq. (6)'s initial multipliers (default 0): a warm start passes its solution's.

    Returns
    -------
    LaneResult
        In the layout's own axes: q (4, *L), w (K, 2, *L), the rest (*L).
    """
    K = w0.shape[0]
    nd = 3 + 2 * K
    dtype = w0.dtype
    rho = jnp.asarray(opts.rho, dtype)
    seg = opts.segment
    w0 = ops.project(w0)
    lanes = q0.shape[1:]  # L: () or (B,)

    has_polish = bool(opts.polish_iterations) and seg
    n_polish = opts.polish_iterations if polish is None else polish

    def body(_, st: SolverState, seg) -> SolverState:
        H, g = ops.normal_equations(st.q, st.w, st.corr, st.lam, rho, seg)
        dg = jnp.diagonal(H, axis1=0, axis2=1).T  # (nd, *L)
        floor = 1e-6 * jnp.max(dg, axis=0) + 1e-12
        eye = jnp.eye(nd, dtype=dtype)[(slice(None), slice(None)) + (None,) * len(lanes)]
        A = H + eye * (st.mu * (dg + floor) + floor)[:, None]
        # the active set: actuators on the rim whose gradient points outwards, then also those
        # whose step (coupled through A to the others) would still leave the disk; a bound the
        # step only grazed would otherwise be clipped, and the step's decrease be mispredicted
        rim = ops.on_rim(st.w)
        active = rim & (radial(g, st.w) < 0)

        def step(active):
            Ar, gr = active_set_system(A, g, st.w, active)
            return ops.solve(Ar, -gr)

        delta = step(active)
        delta = step(active | (rim & (radial(delta, st.w) > 0)))
        q_new = ops.rotate(st.q, delta[:3])
        w_new = ops.project(st.w + delta[3:].reshape(st.w.shape))
        # Gauss-Newton predicted decrease, relative, of the step actually taken (after the
        # projection onto eq. (8)'s disk, which may shorten it): small means stationary
        taken = jnp.concatenate([delta[:3], (w_new - st.w).reshape(delta[3:].shape)])
        Hd = jnp.sum(H * taken[None], axis=1)
        pred = -jnp.sum(taken * (g + 0.5 * Hd), axis=0) / jnp.maximum(st.cost, 1e-12)
        corr_new, f_new = ops.trial(q_new, w_new, st.lam, rho, seg)
        ok = jnp.isfinite(f_new) & (f_new < st.cost) & jnp.all(jnp.isfinite(delta), axis=0)
        q, w, corr, f = _where_lanes(ok, (q_new, w_new, corr_new, f_new), (st.q, st.w, st.corr, st.cost))
        mu = jnp.where(ok, jnp.maximum(st.mu / 3, 1e-9), jnp.minimum(st.mu * 4, 1e9))
        return st._replace(q=q, w=w, corr=corr, cost=f, mu=mu, pred=pred, accepted=st.accepted + ok.astype(jnp.int32))

    def multiplier(st: SolverState) -> SolverState:
        cval = ops.constraint(st.q)
        lam_new = jnp.maximum(0.0, st.lam - rho * cval)
        # only eq. (6)'s term depends on the multiplier: update it rather than re-evaluate
        f = st.cost + penalty(cval, lam_new, rho) - penalty(cval, st.lam, rho)
        return st._replace(cost=f, lam=lam_new)

    def start_polish(st: SolverState) -> SolverState:
        # a few steps on eq. (4) point-to-point as written (nearest vertices at the
        # point-to-segment optimum): the objective the paper (and SLSQP) minimises; the
        # status comes from the last step, as without polish (pred reset: every lane takes
        # at least one polish step)
        pcorr = ops.nearest(st.q, st.w, st.corr)
        cost = ops.cost(st.q, st.w, pcorr, st.lam, rho, False)
        return st._replace(corr=pcorr, cost=cost, pred=jnp.full_like(st.pred, jnp.inf))

    def outer(k, st: SolverState) -> SolverState:
        if not has_polish:
            return multiplier(jax.lax.fori_loop(0, iterations, lambda i, s_: body(i, s_, seg), st))
        # pass k == rounds is the polish: the same step, its mode a traced flag (point-to-point
        # is point-to-segment with t = 0), so the program holds one copy of the step
        on = jnp.asarray(k < rounds)  # an array also where k is a Python int (eager, disable_jit)
        st = jax.lax.cond(on, lambda s_: s_, start_polish, st)
        n = jnp.where(on, iterations, n_polish)
        # the polish exits early: a converged lane is frozen (its state is that of the step it
        # converged at, whatever its chunk's other lanes do, so results stay bitwise
        # independent of the chunking), and the loop ends when every lane of the chunk is (the
        # finish's re-runs of a few unconverged problems no longer pay every step for a whole
        # padded chunk)
        done = lambda s_: ~on & is_converged(s_.pred, s_.cost, s_.mu, opts)

        def step(c):
            i, s_ = c
            frozen = done(s_)
            new = body(i, s_, on)
            return i + 1, _where_lanes(frozen, s_, new)

        cond = lambda c: (c[0] < n) & ~jnp.all(done(c[1]))
        st = jax.lax.while_loop(cond, step, (jnp.zeros((), jnp.int32), st))[1]
        return jax.lax.cond(on, multiplier, lambda s_: s_, st)

    lam = jnp.zeros(lanes, dtype) if lam0 is None else jnp.asarray(lam0, dtype)
    corr, f = ops.trial(q0, w0, lam, rho, seg)
    st = SolverState(
        q0,
        w0,
        corr,
        f,
        jnp.full(lanes, opts.damping, dtype),
        lam,
        jnp.full(lanes, jnp.inf, dtype),
        jnp.zeros(lanes, jnp.int32),
    )
    st = jax.lax.fori_loop(0, rounds + 1 if has_polish else rounds, outer, st)
    q, w = st.q, st.w
    cval = ops.constraint(q)
    zero = jnp.zeros(lanes, dtype)
    if has_polish:
        # every accepted polish step keeps the nearest vertices at its point, so its cost is
        # eq. (4) point-to-point itself (plus eq. (6)'s term at lam): no final nearest pass
        F_point = st.cost - penalty(cval, st.lam, rho)
        F = F_point + penalty(cval, zero, rho)  # the solver's objective at lam = 0
    else:
        F_point = ops.point_objective(q, w)
        F = ops.cost(q, w, st.corr, zero, rho, seg)
    finite = jnp.isfinite(F) & jnp.all(jnp.isfinite(q), axis=0) & jnp.all(jnp.isfinite(w), axis=(0, 1))
    status = status_code(finite, cval, st.pred, st.cost, st.mu, opts)
    return LaneResult(q, w, F_point, F, cval, status, st.accepted, st.lam)
