"""The batched fit: eq. (4) under constraints (5)-(9), for every problem lane at once.

A lane is one (configuration, aorta position, initial guess). Each lane runs the same fixed
number of iterations of a projected Levenberg-Marquardt method inside a few augmented-
Lagrangian rounds, then a few polish steps on eq. (4) point-to-point as written, so a whole
chunk of lanes is one compiled program:

* (5) and (7): the rotation is a unit quaternion updated through the exponential map
  (:func:`~jaxcath.kinematics.quat_retract`), so it never leaves the unit sphere;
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
:func:`~jaxcath.lane_solver.solve_lanes`, the same arithmetic with the lane axis last, which
XLA:CPU runs about 3x faster (``benchmarks/lane_profile.py``). Tests hold them equal.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .aorta import arc_length
from .lane_chain import Chain
from .lane_solver import Lanes, penalty, solve_lanes
from .kinematics import chain_points, hat, project_bending, quat_retract, quat_to_matrix, safe_norm
from .solution import CONVERGED, INFEASIBLE, ITERATION_LIMIT, NON_FINITE, STATUS_NAMES, FitOptions, LaneResult  # noqa: F401
from .objective import (closest_on_segment, correspondences, curve_residuals, half_mean_weights, point_residual,
                        point_to_point_objective)


class SweepData(NamedTuple):
    """Arrays shared by every lane of a sweep (traced; gathered per lane).

    part_length : (C, NP) mm; part_actuator : (C, NP) int; sample_part : (C, P) int;
    sample_s : (C, P) mm; sample_mask : (C, P) bool; kappa_max : (C, K) 1/mm;
    actuator_mask : (C, K) bool; length : (C,) mm;
    aorta : (M + T, 3) mm, the aorta centre line padded with its last point;
    aorta_s : (M + T,) mm, its arc length, padded with +inf (never inside a window).
    """

    part_length: jax.Array
    part_actuator: jax.Array
    sample_part: jax.Array
    sample_s: jax.Array
    sample_mask: jax.Array
    kappa_max: jax.Array
    actuator_mask: jax.Array
    length: jax.Array
    aorta: jax.Array
    aorta_s: jax.Array


#: Stacked centre-line lengths and window sizes are rounded up to these multiples (static shapes).
_AORTA_QUANTUM = 256
_WINDOW_QUANTUM = 4


def make_sweep_data(batch, centerline, window: int, dtype=jnp.float32) -> SweepData:
    """Device arrays for a sweep from a :class:`~jaxcath.design.DesignBatch` and a centre line.

    ``centerline`` is one (M, 3) array (mm) or a sequence of them (a cohort): each is padded
    with ``window`` copies of its last point (arc length +inf), so no window reaches into the
    next patient; :func:`centerline_offsets` gives where each one starts.
    """
    cls = [np.asarray(centerline, float)] if np.ndim(centerline[0]) == 1 else [np.asarray(c, float) for c in centerline]
    pad_pts = np.concatenate([np.concatenate([cl, np.repeat(cl[-1:], window, axis=0)]) for cl in cls])
    pad_s = np.concatenate([np.concatenate([arc_length(cl), np.full(window, np.inf)]) for cl in cls])
    # round the length up so anatomies of similar size share one compiled program (and the
    # persistent cache): a new patient's sweep then skips compilation
    extra = -len(pad_pts) % _AORTA_QUANTUM
    pad_pts = np.concatenate([pad_pts, np.repeat(pad_pts[-1:], extra, axis=0)])
    pad_s = np.concatenate([pad_s, np.full(extra, np.inf)])
    f = lambda a: jnp.asarray(a, dtype)
    i = lambda a: jnp.asarray(a, jnp.int32)
    return SweepData(f(batch.part_length), i(batch.part_actuator), i(batch.sample_part),
                     f(batch.sample_s), jnp.asarray(batch.sample_mask), f(batch.kappa_max),
                     jnp.asarray(batch.actuator_mask), f(batch.length), f(pad_pts), f(pad_s))


def centerline_offsets(centerlines, window: int) -> np.ndarray:
    """(n,) int: where each centre line starts in :class:`SweepData`'s stacked ``aorta``."""
    sizes = np.array([len(c) + window for c in centerlines])
    return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


def window_size(length_max: float, centerline) -> int:
    """Static window length T: enough aorta points to cover the longest catheter.

    ``centerline``: one (M, 3) array or a sequence of them. T is the most points any window
    needs (those within ``length_max`` of arc length from its first point, which
    :func:`gather_problem` keeps), at least the nominal count for the median spacing, rounded
    up to a multiple of 4: anatomies resampled at the same spacing then share one program."""
    cls = [centerline] if np.ndim(centerline[0]) == 1 else centerline
    n = 2
    for c in cls:
        s = arc_length(np.asarray(c, float))
        need = np.searchsorted(s, s + length_max + 1e-3, side="right") - np.arange(len(s))
        nominal = int(np.ceil(length_max / max(float(np.median(np.diff(s))), 1e-6))) + 1
        n = max(n, int(need.max()), nominal)
    return -(-n // _WINDOW_QUANTUM) * _WINDOW_QUANTUM


def gather_lanes(data: SweepData, c: jax.Array, j: jax.Array, T: int) -> Lanes:
    """:class:`~jaxcath.lane_solver.Lanes` of problems (configuration c (B,), window start j
    (B,)): :func:`gather_problem`'s fields, gathered straight into lane-minor layout.

    Equal to ``to_lanes(vmap(gather_problem))`` (tested), but without its transposes: XLA:CPU
    fused those into the nearest-vertex kernels outside the solver's loops, which then ran 10x
    slower than inside them.
    """
    def cols(x):  # rows (C, n) of configurations c -> (n, B): one scalar gather, lane-minor
        n = x.shape[1]
        return jnp.take(x.reshape(-1), c[None] * n + jnp.arange(n)[:, None], mode="clip")
    idx = j[None] + jnp.arange(T)[:, None]  # (T, B)
    aorta_t = data.aorta.T  # (3, M)
    window = jnp.stack([jnp.take(aorta_t[k], idx, mode="clip") for k in range(3)])  # (3, T, B)
    ws = jnp.take(data.aorta_s, idx, mode="clip") - data.aorta_s[j][None]
    qmask = ws <= data.length[c][None] + 1e-3
    d = jnp.take(aorta_t, j + 1, axis=1) - jnp.take(aorta_t, j, axis=1)
    chain = Chain(cols(data.part_length), cols(data.part_actuator), cols(data.sample_part), cols(data.sample_s))
    lanes = Lanes(chain, cols(data.sample_mask), cols(data.kappa_max), cols(data.actuator_mask), window[:, 0],
                  d / safe_norm(d, axis=0), window, qmask)
    # why: stored once; fused into the first nearest-vertex pass, the masks were recomputed
    # for every (point, window point) pair
    return jax.lax.optimization_barrier(lanes)


class Problem(NamedTuple):
    """The geometry of one problem, gathered from :class:`SweepData`."""

    part_length: jax.Array
    part_actuator: jax.Array
    sample_part: jax.Array
    sample_s: jax.Array
    pmask: jax.Array
    kappa_max: jax.Array
    amask: jax.Array
    origin: jax.Array
    direction: jax.Array
    window: jax.Array
    qmask: jax.Array


def gather_problem(data: SweepData, c: jax.Array, j: jax.Array, T: int) -> Problem:
    """Rows of configuration ``c`` and the aorta window ``C2,r`` starting at point ``j``."""
    win = jax.lax.dynamic_slice_in_dim(data.aorta, j, T, axis=0)
    ws = jax.lax.dynamic_slice_in_dim(data.aorta_s, j, T) - data.aorta_s[j]
    qmask = ws <= data.length[c] + 1e-3
    d = data.aorta[j + 1] - data.aorta[j]
    return Problem(data.part_length[c], data.part_actuator[c], data.sample_part[c], data.sample_s[c],
                   data.sample_mask[c], data.kappa_max[c], data.actuator_mask[c], win[0],
                   d / safe_norm(d), win, qmask)


def problem_points(pb: Problem, q: jax.Array, w: jax.Array) -> jax.Array:
    """Catheter centre line (P, 3) of a problem's parameters."""
    return chain_points(q, pb.origin, w, pb.part_length, pb.part_actuator, pb.sample_part, pb.sample_s)


def _correspondences(pb: Problem, p: jax.Array, segment: bool):
    return correspondences(p, pb.pmask, pb.window, pb.qmask, segment)


def _residuals(pb: Problem, q, w, corr, lam, rho, segment: bool):
    p = problem_points(pb, q, w)
    r1 = curve_residuals(p, pb.pmask, pb.window, pb.qmask, corr[0], segment)
    r2 = curve_residuals(pb.window, pb.qmask, p, pb.pmask, corr[1], segment)
    cval = quat_to_matrix(q)[:, 0] @ pb.direction
    r3 = jnp.sqrt(rho / 2) * jnp.maximum(0.0, lam / rho - cval)
    return jnp.concatenate([r1.ravel(), r2.ravel(), r3[None]]), p, cval


def residuals_and_jacobian(pb: Problem, q, w, corr, lam, rho, segment: bool):
    """Residuals r (3P + 3T + 1,) at (q, w) and their Jacobian J (.., 3 + 2K) with respect to
    the step (body rotation increment, bending-vector increment), by the chain rule.

    Equal to ``jacfwd`` of :func:`_residuals` through :func:`~jaxcath.kinematics.quat_retract`
    (tested), but cheaper: the rotation's Jacobian is analytic (``dp/domega = -R hat(x)``),
    forward mode runs only over the bending vectors of the catheter in its own frame, and each
    residual is differentiated with respect to the one or two points it depends on.
    """
    K = w.shape[0]
    ident = jnp.array([1.0, 0.0, 0.0, 0.0], w.dtype)

    def local(wf):
        x = chain_points(ident, jnp.zeros(3, w.dtype), wf.reshape(K, 2), pb.part_length, pb.part_actuator,
                         pb.sample_part, pb.sample_s)
        return x, x

    Jx, x = jax.jacfwd(local, has_aux=True)(w.ravel())  # (P, 3, 2K), (P, 3)
    R = quat_to_matrix(q)
    p = pb.origin + x @ R.T
    Jrot = -jnp.einsum("ij,pjk->pik", R, jax.vmap(hat)(x))
    Jp = jnp.concatenate([Jrot, jnp.einsum("ij,pjk->pik", R, Jx)], axis=-1)  # (P, 3, nd)

    def one1(pi, g):
        return point_residual(pi, pb.window, pb.qmask, g, segment)

    wp = half_mean_weights(pb.pmask)
    r1 = jax.vmap(one1)(p, corr[0]) * wp[:, None]
    M1 = jax.vmap(jax.jacfwd(one1))(p, corr[0]) * wp[:, None, None]
    J1 = jnp.einsum("pij,pjk->pik", M1, Jp)

    h = corr[1]
    last = p.shape[0] - 1
    h1 = jnp.minimum(h + 1, last)
    hb = jnp.where(pb.pmask[h1], h1, h) if segment else h

    def one2(ql, pa, pbb):
        return ql - closest_on_segment(ql, pa, pbb) if segment else ql - pa

    wq = half_mean_weights(pb.qmask)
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


def solve_problem(pb: Problem, q0: jax.Array, w0: jax.Array, opts: FitOptions, iterations=None,
                  rounds=None) -> LaneResult:
    """Solve one problem from one initial guess (the per-lane kernel; ``vmap`` it).

    Parameters
    ----------
    pb : Problem
    q0 : (4,) float
        Initial unit quaternion.
    w0 : (K, 2) float, 1/mm
        Initial bending vectors.
    iterations : int or () int array, optional
        LM steps per augmented-Lagrangian round; default ``opts.iterations``.
    rounds : int or () int array, optional
        Augmented-Lagrangian rounds; default ``opts.outer_iterations``.
    """
    K = w0.shape[0]
    nd = 3 + 2 * K
    dtype = w0.dtype
    rho = jnp.asarray(opts.rho, dtype)
    seg = opts.segment
    w0 = project_bending(w0, pb.kappa_max, pb.amask)

    def cost_at(q, w, lam, seg=seg):
        p = problem_points(pb, q, w)
        corr = _correspondences(pb, p, seg)
        r, _, _ = _residuals(pb, q, w, corr, lam, rho, seg)
        return corr, jnp.sum(r * r)

    def body(_, st, seg=seg):
        q, w, corr, cost, mu, lam, pred, acc = st

        r, J = residuals_and_jacobian(pb, q, w, corr, lam, rho, seg)
        H = J.T @ J
        g = J.T @ r
        dg = jnp.diag(H)
        floor = 1e-6 * jnp.max(dg) + 1e-12
        A = H + mu * jnp.diag(dg + floor) + floor * jnp.eye(nd, dtype=dtype)
        delta = jnp.linalg.solve(A, -g)
        # Gauss-Newton predicted decrease of this step, relative: small means stationary
        pred = -(g @ delta + 0.5 * delta @ (H @ delta)) / jnp.maximum(cost, 1e-12)
        q_new = quat_retract(q, delta[:3])
        w_new = project_bending(w + delta[3:].reshape(K, 2), pb.kappa_max, pb.amask)
        corr_new, cost_new = cost_at(q_new, w_new, lam, seg)
        ok = jnp.isfinite(cost_new) & (cost_new < cost) & jnp.all(jnp.isfinite(delta))
        pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(ok, x, y), a, b)
        q, w, corr, cost = pick((q_new, w_new, corr_new, cost_new), (q, w, corr, cost))
        mu = jnp.where(ok, jnp.maximum(mu / 3, 1e-9), jnp.minimum(mu * 4, 1e9))
        return q, w, corr, cost, mu, lam, pred, acc + ok.astype(jnp.int32)

    def outer(_, st):
        q, w, corr, cost, mu, lam, pred, acc = jax.lax.fori_loop(0, n_inner, body, st)
        cval = quat_to_matrix(q)[:, 0] @ pb.direction
        lam_new = jnp.maximum(0.0, lam - rho * cval)
        # only eq. (6)'s term depends on the multiplier: update it rather than re-evaluate
        cost = cost + penalty(cval, lam_new, rho) - penalty(cval, lam, rho)
        return q, w, corr, cost, mu, lam_new, pred, acc

    n_inner = opts.iterations if iterations is None else iterations
    lam = jnp.zeros((), dtype)
    corr, cost = cost_at(q0, w0, lam)
    init = (q0, w0, corr, cost, jnp.asarray(opts.damping, dtype), lam, jnp.asarray(jnp.inf, dtype),
            jnp.zeros((), jnp.int32))
    n_outer = opts.outer_iterations if rounds is None else rounds
    q, w, corr, cost, mu, lam, pred, acc = jax.lax.fori_loop(0, n_outer, outer, init)
    if opts.polish_iterations and seg:
        # a few steps on eq. (4) point-to-point as written (nearest vertices), from the
        # point-to-segment optimum: the objective the paper (and SLSQP) minimises
        pcorr, pcost = cost_at(q, w, lam, False)
        q, w, _, _, mu, lam, pred, acc = jax.lax.fori_loop(
            0, opts.polish_iterations, lambda i, s_: body(i, s_, False), (q, w, pcorr, pcost, mu, lam, pred, acc))

    r, p, cval = _residuals(pb, q, w, corr, jnp.zeros((), dtype), rho, seg)
    F_point = point_to_point_objective(p, pb.pmask, pb.window, pb.qmask)
    # the solver's objective at lam = 0: after the polish it is eq. (4) point-to-point itself
    F = F_point + penalty(cval, jnp.zeros((), dtype), rho) if opts.polish_iterations and seg else jnp.sum(r * r)
    finite = jnp.isfinite(F) & jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(w))
    # converged: the last step's predicted relative decrease was below ftol (first-order
    # stationary in the LM metric), the cost vanished, or no step can make progress any more
    converged = (pred <= opts.ftol) | (cost <= 1e-10) | (mu >= 1e8)
    status = jnp.where(~finite, NON_FINITE,
                       jnp.where(cval < -opts.constraint_tol, INFEASIBLE,
                                 jnp.where(converged, CONVERGED, ITERATION_LIMIT)))
    return LaneResult(q, w, F, F_point, cval, status.astype(jnp.int32), acc)


def _solve_chunk(data: SweepData, c, j, q0, w0, opts: FitOptions, T: int, iterations=None,
                 rounds=None) -> LaneResult:
    """Lanes (B,) of problems from initial guesses q0 (B, 4), w0 (B, K, 2): the lane-minor
    kernel (:func:`~jaxcath.lane_solver.solve_lanes`), equal to ``vmap`` of
    :func:`solve_problem` (tested) and about 3x faster on the CPU."""
    return solve_lanes(gather_lanes(data, c, j, T), q0.T, jnp.moveaxis(w0, 0, -1), opts, iterations, rounds)


def _chunk_program(opts: FitOptions, T: int):
    """The jitted chunk solver: one single-device program.

    Not split across devices with ``shard_map``: XLA compiles an SPMD-partitioned program
    differently from a single-device one (other fusions, other float32 rounding), so results
    then depended on the device count (1 device against 2 or 4 moved a score by 6e-4 and could
    swap close ranks). :class:`LaneSolver` runs this one program from several host threads
    instead, so every lane gets bitwise the same result on any machine with the same build.
    """
    fn = lambda data, c, j, q0, w0, n, m: _solve_chunk(data, c, j, q0, w0, opts, T, n, m)
    return jax.jit(fn, compiler_options=solver_compiler_options())


def solver_compiler_options() -> dict:
    """XLA options for the solver's programs: on the CPU, no YNNPACK fusions.

    XLA:CPU's YNNPACK reduction fusion (on by default in jaxlib 0.10) miscompiles the
    lane-minor chain in float32: two fused reductions feeding one sum came out wrong by
    hundreds of mm. ``tests/test_pipeline.py`` found it: its sweep runs in a process where
    JAX started with XLA's default flags. The CLI also turns the reduce fusion off
    process-wide, but a library user may have started JAX first, so the solver's own programs
    say it.
    """
    return {"xla_cpu_experimental_ynn_fusion_type": ""} if jax.default_backend() == "cpu" else {}


#: Compiled chunk programs by (options, window, argument shapes): a new sweep with the same
#: padded shapes (other configurations, another aorta of the same size) reuses its program.
_COMPILED: dict = {}


def default_workers() -> int:
    """Host threads that feed the solver: two per core this process may use, at most 16.

    Two per core, because each call also has host work (padding, transfers) that holds the GIL:
    while one thread's chunk runs in XLA, another prepares its own. On 2 cores, with 256-lane
    chunks, the default sweep's fit took 5.8 s with 2 threads and 4.7 s with 3, 4 or 6 (the
    old ``shard_map`` over 2 devices: 5.0 s, same session); 128-lane chunks with 4 threads
    were as fast or faster (``benchmarks/README.md``)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(2, min(2 * n, 16))


class LaneSolver:
    """Solves any number of lanes in fixed-size chunks with one compiled program.

    ``workers`` host threads each take the next chunk and run the compiled program on it; XLA
    runs the calls concurrently, and as each lane's arithmetic does not depend
    on the others in its chunk, the result is bitwise the same for any number of workers,
    chunk size or device count (tested).

    Parameters
    ----------
    data : SweepData
    opts : FitOptions
    T : int
        Aorta window size (static).
    chunk : int
        Lanes per compiled call; the last chunk is padded.
    n_actuators : int
    workers : int, optional
        Host threads (default :func:`default_workers`).
    """

    def __init__(self, data: SweepData, opts: FitOptions, T: int, chunk: int, n_actuators: int,
                 workers: int | None = None):
        self.data, self.opts, self.T, self.chunk, self.K = data, opts, T, chunk, n_actuators
        self.workers = default_workers() if workers is None else max(1, int(workers))
        self.dtype = data.aorta.dtype
        self._compiled = None
        self.compile_s = 0.0

    def _args(self, c, j, q0, w0, iterations=None, rounds=None):
        n = self.opts.iterations if iterations is None else iterations
        m = self.opts.outer_iterations if rounds is None else rounds
        return (self.data, jnp.asarray(c, jnp.int32), jnp.asarray(j, jnp.int32), jnp.asarray(q0, self.dtype),
                jnp.asarray(w0, self.dtype), jnp.asarray(n, jnp.int32), jnp.asarray(m, jnp.int32))

    def compile(self) -> float:
        """Compile the chunk program (or reuse one of the same shapes); returns the seconds
        it took (0 when reused)."""
        if self._compiled is None:
            t0 = time.perf_counter()
            B, K = self.chunk, self.K
            args = self._args(np.zeros(B), np.zeros(B), np.tile([1.0, 0, 0, 0], (B, 1)), np.zeros((B, K, 2)))
            key = (self.opts, self.T, str(jax.devices()[0].platform),
                   tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves(args)))
            if key not in _COMPILED:
                _COMPILED[key] = _chunk_program(self.opts, self.T).lower(*args).compile()
            self._compiled = _COMPILED[key]
            self.compile_s = time.perf_counter() - t0
        return self.compile_s

    def solve(self, c: np.ndarray, j: np.ndarray, q0: np.ndarray, w0: np.ndarray,
              progress=None, iterations: int | None = None, rounds: int | None = None) -> dict[str, np.ndarray]:
        """Solve lanes (N,) from initial guesses q0 (N, 4), w0 (N, K, 2); numpy results.
        ``iterations`` and ``rounds`` override the LM steps per round and the number of
        augmented-Lagrangian rounds (same compiled program)."""
        self.compile()
        N = len(c)
        B = self.chunk
        if N == 0:
            return {k: np.zeros((0,)) for k in LaneResult._fields}
        starts = list(range(0, N, B))
        outs: list = [None] * len(starts)
        lock = threading.Lock()

        def run(k: int) -> None:
            sl = slice(starts[k], min(starts[k] + B, N))
            n = sl.stop - sl.start
            pad = lambda a: np.concatenate([a[sl], np.repeat(a[sl][:1], B - n, axis=0)]) if n < B else a[sl]
            res = self._compiled(*self._args(pad(c), pad(j), pad(q0), pad(w0), iterations, rounds))
            outs[k] = {f: np.asarray(x)[:n] for f, x in res._asdict().items()}
            if progress is not None:
                with lock:
                    progress.update(n)

        workers = min(self.workers, len(starts))
        if workers == 1:
            for k in range(len(starts)):
                run(k)
        else:
            pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxcath-solve")
            try:
                for f in [pool.submit(run, k) for k in range(len(starts))]:
                    f.result()
            finally:  # on Ctrl-C or SIGTERM: drop the queued chunks, wait only for the running ones
                pool.shutdown(wait=True, cancel_futures=True)
        return {k: np.concatenate([o[k] for o in outs]) for k in LaneResult._fields}
