"""The lane-minor layout: :func:`~jaxcath.fit.loop.solve` for B problems at once, the lane axis last.

The method (rounds, steps, accept/reject, polish, status) is :mod:`~jaxcath.fit.loop`'s,
shared with the per-problem reference (:mod:`~jaxcath.fit.reference`, tested equal to this);
this module is the layout's :class:`~jaxcath.fit.loop.SolverOps` (:func:`lane_ops`): every
array carries the lane axis last (see :mod:`~jaxcath.fit.lane_chain` for why), and:

* the point Jacobian comes from the chain rule (:func:`~jaxcath.fit.lane_chain.points_and_jacobian`);
* the residual Jacobians are written out (projection onto a segment), and the normal
  equations ``J^T J``, ``J^T r`` are formed directly, without materialising J;
* the 7x7 damped system is solved by an unrolled Cholesky factorisation on lane rows;
* nearest vertices come from one min-reduction per direction over packed (distance, index)
  integer keys (:func:`nearest`): XLA:CPU's variadic argmin reduction was 8x slower;
* the problems' geometry is a :class:`~jaxcath.fit.problem.Problem` in this layout
  (:func:`~jaxcath.fit.problem.gather_lanes`; :func:`~jaxcath.fit.problem.to_lanes` converts
  a ``vmap``-ped per-problem one: tests, benchmarks).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from ..catheter.kinematics import on_bending_rim, project_bending, quat_retract
from . import lane_chain as lc
from .loop import SolverOps, penalty, solve
from .objective import half_mean_weights
from .problem import Problem
from .solution import FitOptions, LaneResult

#: Masked points are moved this far away (mm) instead of masking the distance matrix.
_FAR = 1e6


def gather(curve: jax.Array, idx: jax.Array) -> jax.Array:
    """Rows ``curve[:, idx[m, b], b]``: (C, n, B) gathered at (m, B) indices to (C, m, B).

    One scalar gather per channel: a single gather of (C,)-slices comes out lane-major and
    XLA:CPU transposes it back inside every consumer, which made the normal equations 1.5x
    slower. The indices are always in range (nearest vertices, clamped neighbours), so
    the bounds handling is dropped (3x faster gathers).
    """
    return jnp.stack([take(curve[c], idx) for c in range(curve.shape[0])])


def take(x: jax.Array, idx: jax.Array) -> jax.Array:
    """``x[idx[m, b], b]`` (m, B) of x (n, B), for in-range indices."""
    return jnp.take_along_axis(x, idx, axis=0, mode="promise_in_bounds")


def nearest(p: jax.Array, pmask: jax.Array, q: jax.Array, qmask: jax.Array):
    """Nearest real vertices both ways between p (3, P, B) and q (3, T, B).

    Returns indices (P, B) into q and (T, B) into p, and the squared distances (P, B), (T, B)
    to them (mm^2).

    Each direction is one min-reduction of an integer key: the squared distance's bits with
    the vertex index in the lowest mantissa bits (non-negative floats order as their bit
    patterns). So the (P, T, B) distance matrix is never stored, and of distances equal to
    within ``2**-(mantissa - index bits)`` (1.5e-5 relative in float32) the first index wins,
    as argmin picks the first of equal ones.
    """
    pf = jnp.where(pmask[None], p, -_FAR)
    qf = jnp.where(qmask[None], q, _FAR)
    # (P, T, B), written out: a sum over the size-3 axis is a reduction that XLA:CPU stores
    # first; elementwise, it is recomputed inside each of the two min-reductions instead
    diff = pf[:, :, None] - qf[:, None]
    d2 = diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2]
    P, T = d2.shape[0], d2.shape[1]
    ikind = jnp.int64 if d2.dtype == jnp.float64 else jnp.int32
    low = (1 << max(P - 1, T - 1, 1).bit_length()) - 1
    key = jax.lax.bitcast_convert_type(d2, ikind) & ~low
    a_p = jnp.min(key | jnp.arange(T, dtype=ikind)[None, :, None], axis=1) & low
    a_q = jnp.min(key | jnp.arange(P, dtype=ikind)[:, None, None], axis=0) & low
    a_p, a_q = a_p.astype(jnp.int32), a_q.astype(jnp.int32)
    sq = lambda x, y: jnp.sum((x - y) ** 2, axis=0)
    return a_p, a_q, sq(p, gather(q, a_p)), sq(q, gather(p, a_q))


def segment_ends(curve: jax.Array, mask: jax.Array, g: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Ends (C, m, B) of segments g (m, B) of ``curve`` (C, n, B); past the last real point a
    segment degenerates to its first point."""
    g1 = jnp.minimum(g + 1, curve.shape[1] - 1)
    a = gather(curve, g)
    b = jnp.where(take(mask, g1)[None], gather(curve, g1), a)
    return a, b


def project(x: jax.Array, a: jax.Array, b: jax.Array, segment=True):
    """Closest points on segments [a, b] to x, all (3, m, B); also t (m, B), b - a and
    ``|b - a|^2 + 1e-12``.

    ``segment`` may be a traced () bool: where it is False, t is 0, so the "closest point" is
    the first end a, the nearest vertex (point-to-point, eq. (3) as written), exactly.
    """
    ab = b - a
    n2 = jnp.sum(ab * ab, axis=0) + 1e-12
    t = jnp.clip(jnp.sum((x - a) * ab, axis=0) / n2, 0.0, 1.0)
    if segment is not True:
        t = jnp.where(segment, t, 0.0)
    return a + t * ab, t, ab, n2


def refine(x: jax.Array, curve: jax.Array, mask: jax.Array, near: jax.Array) -> jax.Array:
    """Closest segment (m, B) of ``curve`` for points x (3, m, B) whose nearest real vertex is
    ``near``: the closer of the segments before and after it."""
    prev = jnp.maximum(near - 1, 0)
    dist = lambda g: jnp.sum((x - project(x, *segment_ends(curve, mask, g))[0]) ** 2, axis=0)
    return jnp.where(dist(prev) < dist(near), prev, near)


def correspondences(lanes: Problem, p: jax.Array, segment, keep_nearest: bool = False):
    """Frozen correspondences both ways: (P, B) segments of the window, (T, B) of the catheter
    (with ``segment=False``, nearest vertices; ``segment`` may be a traced () bool). ``keep_nearest``
    appends the nearest vertices (4 arrays): the point-to-point polish starts from them."""
    a_p, a_q, _, _ = nearest(p, lanes.pmask, lanes.window, lanes.qmask)
    if segment is False:
        return (a_p, a_q) * (2 if keep_nearest else 1)
    seg = refine(p, lanes.window, lanes.qmask, a_p), refine(lanes.window, p, lanes.pmask, a_q)
    if segment is not True:
        seg = jnp.where(segment, seg[0], a_p), jnp.where(segment, seg[1], a_q)
    return seg + (a_p, a_q) if keep_nearest else seg


def constraint(lanes: Problem, q: jax.Array) -> jax.Array:
    """Eq. (6)'s value ``T(z) u0 . d`` (B,) at the proximal end."""
    return jnp.sum(lc.quat_matrix(q)[:, 0] * lanes.direction, axis=0)


def cost(lanes: Problem, q, w, corr, lam, rho, segment) -> jax.Array:
    """The solver's objective (B,): eq. (4) with frozen correspondences plus the
    augmented-Lagrangian term of eq. (6). ``segment``: bool, or a traced () bool (:func:`project`)."""
    p = lc.points(q, lanes.origin, w, lanes.chain)
    a, b = segment_ends(lanes.window, lanes.qmask, corr[0])
    r1 = p - (project(p, a, b, segment)[0] if segment is not False else a)
    pa, pb = segment_ends(p, lanes.pmask, corr[1])
    r2 = lanes.window - (project(lanes.window, pa, pb, segment)[0] if segment is not False else pa)
    wp2 = half_mean_weights(lanes.pmask, lanes.window.dtype) ** 2
    wq2 = half_mean_weights(lanes.qmask, lanes.window.dtype) ** 2
    return (
        jnp.sum(wp2 * jnp.sum(r1 * r1, axis=0), axis=0)
        + jnp.sum(wq2 * jnp.sum(r2 * r2, axis=0), axis=0)
        + penalty(constraint(lanes, q), lam, rho)
    )


def normal_equations(lanes: Problem, q, w, corr, lam, rho, segment):
    """Gauss-Newton normal equations at (q, w): H (nd, nd, B), g (nd, B) and the cost (B,).

    The same model as :func:`cost`; ``H = J^T J`` and ``g = J^T r`` for the residuals of
    :func:`~jaxcath.fit.residuals_and_jacobian`, assembled without forming J. ``segment``: bool,
    or a traced () bool: the point-to-segment terms with t = 0 (so s = 0) are point-to-point's.
    """
    p, Jp = lc.points_and_jacobian(q, lanes.origin, w, lanes.chain)  # (3, P, B), (nd, 3, P, B)
    # why (here and below): materialise once; XLA would otherwise recompute them (gathers,
    # projections) in every consumer fusion, which made this function 2-3x slower
    p, Jp = jax.lax.optimization_barrier((p, Jp))
    nd = Jp.shape[0]
    wp2 = half_mean_weights(lanes.pmask, lanes.window.dtype) ** 2
    wq2 = half_mean_weights(lanes.qmask, lanes.window.dtype) ** 2

    # catheter -> window: r1 = p - proj(p), dr1/dp = I - s ab ab^T with s = 1/|ab|^2 inside
    # the segment (0 at a clipped end), so J1^T J1 = Jp^T Jp - s u u^T with u = ab . Jp: the
    # projected Jacobian is never formed
    a, b = segment_ends(lanes.window, lanes.qmask, corr[0])
    if segment is not False:
        proj, t, ab, n2 = project(p, a, b, segment)
        s = ((t > 0) & (t < 1)).astype(n2.dtype) / n2
        r1, ab, s = jax.lax.optimization_barrier((p - proj, ab, s))
        u = jax.lax.optimization_barrier(jnp.sum(ab[None] * Jp, axis=1))  # (nd, P, B)
        H1, g1 = gram(wp2, Jp, r1, wp2 * s, u, jnp.sum(ab * r1, axis=0))
    else:
        r1 = jax.lax.optimization_barrier(p - a)
        H1, g1 = gram(wp2, Jp, r1)

    # window -> catheter: r2 = x - proj(x) onto the catheter segment [pa, pb]
    h = corr[1]
    h1 = jnp.minimum(h + 1, p.shape[1] - 1)
    hb = jnp.where(take(lanes.pmask, h1), h1, h) if segment is not False else h
    stacked = jnp.concatenate([p[None], Jp]).reshape(3 * (nd + 1), *p.shape[1:])
    gh = gather(stacked, h)
    pa, Ja = gh[:3], gh[3:].reshape(nd, 3, *h.shape)
    x = lanes.window
    if segment is not False:
        ghb = gather(stacked, hb)
        pb, Jb = ghb[:3], ghb[3:].reshape(nd, 3, *h.shape)
        proj, t, ab, n2 = project(x, pa, pb, segment)
        s = ((t > 0) & (t < 1)).astype(n2.dtype) / n2
        e, t, ab, s = jax.lax.optimization_barrier((x - proj, t, ab, s))
        G = Ja + t * (Jb - Ja)
        corr_t = jnp.sum(ab[None] * G, axis=1) - jnp.sum(e[None] * (Jb - Ja), axis=1)
        J2 = -(G - ab[None] * (s * corr_t)[:, None])
    else:
        e, J2 = x - pa, -Ja
    r2, J2 = jax.lax.optimization_barrier((e, J2))
    H2, g2 = gram(wq2, J2, r2)

    # eq. (6) term: a body rotation delta changes u0 . d by delta . (e1 x R^T d); c = (R^T d)_0
    v = jnp.sum(lc.quat_matrix(q) * lanes.direction[:, None], axis=0)  # R^T d
    c = v[0]
    active = lam / rho - c > 0
    r3 = jnp.sqrt(rho / 2) * jnp.maximum(0.0, lam / rho - c)
    zero = jnp.zeros_like(c)
    j3 = jnp.where(active, -jnp.sqrt(rho / 2), 0.0) * jnp.stack([zero, -v[2], v[1]] + [zero] * (nd - 3))

    H = H1 + H2 + j3[:, None] * j3[None]
    g = g1 + g2 + j3 * r3
    f = _sum(wp2 * _dot3(r1, r1)) + _sum(wq2 * _dot3(r2, r2)) + r3 * r3
    return H, g, f


def _dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """Per-point dot products (m, B) of 3-vectors (3, m, B)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sum(x: jax.Array) -> jax.Array:
    """Sum (B,) over the points of (m, B)."""
    return jnp.sum(x, axis=0)


def gram(wt, J, r, ws=None, u=None, ur=None):
    """Weighted Gram matrix and right-hand side of 3-vector residual rows, lane by lane.

    ``H_ij = sum_m wt (J_i . J_j) - ws u_i u_j`` (nd, nd, B) and ``g_i = sum_m wt (J_i . r)
    - ws ur u_i`` (nd, B), for weights wt (m, B), rows J (nd, 3, m, B), residuals r (3, m, B)
    and an optional scalar channel subtracted: weights ws (m, B), rows u (nd, m, B), residual
    ur (m, B).

    One reduction per upper-triangle entry (an entry per reduction was about 5x faster on
    XLA:CPU than one reduction over an (nd, nd, 3, m, B) product; other forms:
    ``benchmarks/compile_time.py --variants``).
    """
    nd = J.shape[0]
    if u is None:
        upper = {(i, j): _sum(wt * _dot3(J[i], J[j])) for i in range(nd) for j in range(i, nd)}
        g = [_sum(wt * _dot3(J[i], r)) for i in range(nd)]
    else:
        assert ws is not None and ur is not None, "gram: the scalar channel needs ws, u and ur"
        upper = {(i, j): _sum(wt * _dot3(J[i], J[j]) - ws * u[i] * u[j]) for i in range(nd) for j in range(i, nd)}
        g = [_sum(wt * _dot3(J[i], r) - ws * ur * u[i]) for i in range(nd)]
    H = jnp.stack([jnp.stack([upper[min(i, j), max(i, j)] for j in range(nd)]) for i in range(nd)])
    return H, jnp.stack(g)


def cholesky_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """Solve ``A x = b`` for symmetric positive definite A (n, n, B), b (n, B), unrolled over
    the small static n; a matrix that is not positive definite gives NaN (the step is then
    rejected)."""
    n = A.shape[0]
    # filled below the diagonal and on it before any entry is read (Any: None until then)
    L: list[list[Any]] = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(A[j, j] - sum((L[j][k] ** 2 for k in range(j)), jnp.zeros_like(b[0])))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros_like(b[0]))) / d
    y: list[jax.Array] = []
    for i in range(n):
        y.append((b[i] - sum((L[i][k] * y[k] for k in range(i)), jnp.zeros_like(b[0]))) / L[i][i])
    x: list[Any] = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), jnp.zeros_like(b[0]))) / L[i][i]
    return jnp.stack(x)


#: quat_retract for (4, B) quaternions and (3, B) increments (per lane, tiny: vmap is fine)
retract = jax.vmap(quat_retract, in_axes=-1, out_axes=-1)


def point_objective(lanes: Problem, q: jax.Array, w: jax.Array) -> jax.Array:
    """Eq. (4) point-to-point as written (B,), mm^2, from one nearest-vertex pass."""
    p = lc.points(q, lanes.origin, w, lanes.chain)
    _, _, m_p, m_q = nearest(p, lanes.pmask, lanes.window, lanes.qmask)
    mean = lambda m, mask: (
        jnp.sum(jnp.where(mask, m, 0.0), axis=0) / jnp.maximum(jnp.sum(mask, axis=0), 1).astype(m.dtype)
    )
    return 0.5 * (mean(m_p, lanes.pmask) + mean(m_q, lanes.qmask))


def lane_ops(lanes: Problem, opts: FitOptions) -> SolverOps:
    """The lane-minor layout's :class:`~jaxcath.fit.loop.SolverOps` for B problems (``L = (B,)``).

    With the polish on, a trial also keeps its nearest vertices in ``corr`` (4 arrays instead
    of 2: :func:`correspondences`' ``keep_nearest``), so the polish starts without another
    nearest-vertex pass, and the rounds' and the polish's steps carry the same structure
    (the mode is then a traced flag of one step: :func:`~jaxcath.fit.loop.solve`).
    """
    keep = bool(opts.polish_iterations) and opts.segment

    def trial(q, w, lam, rho, seg):
        p = lc.points(q, lanes.origin, w, lanes.chain)
        corr = correspondences(lanes, p, seg, keep_nearest=keep)
        return corr, cost(lanes, q, w, corr[:2], lam, rho, seg)

    return SolverOps(
        normal_equations=lambda q, w, corr, lam, rho, seg: normal_equations(lanes, q, w, corr[:2], lam, rho, seg)[:2],
        solve=cholesky_solve,
        rotate=retract,
        project=lambda w: project_bending(w, lanes.kappa_max, lanes.amask),
        on_rim=lambda w: on_bending_rim(w, lanes.kappa_max, lanes.amask),
        trial=trial,
        cost=lambda q, w, corr, lam, rho, seg: cost(lanes, q, w, corr[:2], lam, rho, seg),
        constraint=lambda q: constraint(lanes, q),
        nearest=lambda q, w, corr: corr[2:] * 2,
        point_objective=lambda q, w: point_objective(lanes, q, w),
    )


def solve_lanes(
    lanes: Problem, q0: jax.Array, w0: jax.Array, opts: FitOptions, iterations, rounds, polish=None, lam0=None
) -> LaneResult:
    """Solve B problems from one initial guess each: :func:`~jaxcath.fit.loop.solve` (projected
    LM in augmented-Lagrangian rounds, fixed iteration counts, per-lane accept/reject) over
    :func:`lane_ops`, lane axis last; :func:`~jaxcath.fit.reference.solve_problem` is the same
    loop over one problem.

    Parameters
    ----------
    lanes : Problem
        B problems' geometry, lane axis last (:func:`~jaxcath.fit.problem.gather_lanes`).
    q0 : (4, B) float
        Initial unit quaternions.
    w0 : (K, 2, B) float, 1/mm
        Initial bending vectors.
    iterations : int or () int array
        LM steps per augmented-Lagrangian round; may be traced (one program serves the first
        pass and the cheaper neighbour passes).
    rounds : int or () int array
        Augmented-Lagrangian rounds; may be traced.
    polish : int or () int array, optional
        Point-to-point polish steps (default ``opts.polish_iterations``); may be traced.
    lam0 : (B,) float, optional
        Eq. (6)'s initial multipliers (default 0).

    Returns
    -------
    LaneResult
        Lane axis first (q (B, 4), w (B, K, 2), the rest (B,)), as the per-problem kernel.
    """
    res = solve(lane_ops(lanes, opts), q0, w0, opts, iterations, rounds, polish, lam0)
    mv = lambda x: jnp.moveaxis(x, -1, 0)
    return res._replace(q=mv(res.q), w=mv(res.w))
