"""Sensitivities of a sweep's results to the design and the anatomy, through the fit.

For every problem of a finished sweep, :func:`problem_outputs` is the chain

    parameters p -> the problem's rows (:func:`~jaxcath.catheter.params.design_rows`, the
    anatomy's scale maps) -> the fit x*(p) (:func:`~jaxcath.fit.implicit.implicit_solution`,
    implicit differentiation at the sweep's solution) -> the posed mesh -> d_pj, and
    L_k |w_k| (eq. 11's bending terms)

written for one problem, ``jax.jacfwd`` over p and ``vmap`` over problems. Its values at the
sweep's p are the sweep's own numbers (tested): the penetration is eq. (10) as configured.

**Penetration's derivative.** Each outside vertex x adds ``|x - c|^2``, c its nearest wall
point (vertex or surface, ``penetration.distance``), found on the host at the solution. As the
nearest point of a fixed set, c is locally constant for ``vertex`` and moves only tangentially
for ``surface``, where ``d|x - c|^2 / dx = 2 (x - c)`` exactly (the envelope theorem), so
holding c fixed gives the exact derivative of each smooth piece; the anatomy parameters move c
with the wall (``o + s (m - o) + s r (c - m)``, m its foot on the centre line, see
:mod:`jaxcath.anatomy.transform`). Which vertices are outside is held fixed: the derivative is
that of the piece the design sits on (with ``vertex``, a vertex crossing the wall adds a jump
of about half a wall edge squared, which no derivative sees; ``surface`` is continuous there).

**theta = max_k L_k / R_k,min** over the configuration's positions: the derivative of the
current maximiser (position, actuator). Where the maximum is attained by several (an actuator
on its bound |w| = kappa_max at several positions, the common case), they share one value
``2 pi L / (L + delta)`` and one derivative; where two different ones tie, the derivative is
one-sided, and ``theta_ties`` counts such configurations.
"""

from __future__ import annotations

import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..anatomy.transform import scale_centre, wall_feet
from ..catheter.kinematics import canonical_roll, safe_norm
from ..catheter.mesh import pose_mesh
from ..catheter.params import DesignParams, design_parameters, design_rows
from ..fit.implicit import implicit_solution
from ..fit.problem import Problem, gather_problem, make_sweep_data, window_size
from .score import normalisers
from .sweep import SweepResult

__all__ = [
    "ANATOMY_PARAMETERS",
    "Sensitivity",
    "pose_through_fit",
    "problem_outputs",
    "problem_jacobians",
    "gather_problems",
    "config_rows",
    "sensitivities",
    "segment_distance",
    "parameter_unit",
]

#: The anatomy's parameters, after the design's in the parameter vector.
ANATOMY_PARAMETERS = ("aorta.scale", "aorta.radius_scale")


def parameter_unit(name: str) -> str:
    return "1" if name in ANATOMY_PARAMETERS else "mm"


def segment_distance(fit) -> bool:
    """Whether the solution minimises point-to-segment distances (the last stage of the fit)."""
    return fit.distance == "segment" and fit.polish_iterations == 0


class Sensitivity(NamedTuple):
    """Per configuration (C,) and parameter (NPAR,) (numpy).

    names : (C,) str; parameters : (NPAR,) str; units : (NPAR,) str; value : (C, NPAR);
    present : (C, NPAR) bool (a configuration's own parameters); d_p : (C,) mm; theta : (C,)
    rad; score : (C,) eq. (11) with the sweep's normalisers; d_ref, theta_ref : those
    normalisers (mm, rad); grad_d_p, grad_theta, grad_score : (C, NPAR) d/dp;
    elasticity_score : (C, NPAR) ``(p / S) dS/dp``; theta_ties : configurations whose theta
    has two different maximisers; seconds : the gradient pass's time.
    """

    names: np.ndarray
    parameters: tuple
    units: tuple
    value: np.ndarray
    present: np.ndarray
    d_p: np.ndarray
    theta: np.ndarray
    score: np.ndarray
    d_ref: float
    theta_ref: float
    grad_d_p: np.ndarray
    grad_theta: np.ndarray
    grad_score: np.ndarray
    elasticity_score: np.ndarray
    theta_ties: int
    seconds: float


def pose_through_fit(p, pb: Problem, rows: dict, q_star, w_star, centre, anatomy0, rho: float, segment: bool):
    """The posed mesh of one problem at parameters ``p`` (NPAR,) (the design's, then
    ``aorta.scale``, ``aorta.radius_scale``), through the fit's implicit derivative.

    ``pb`` is the problem as the sweep solved it (its window in the current anatomy's frame);
    ``rows`` its configuration's static rows (:func:`~jaxcath.catheter.params.design_rows`'
    arguments and the mesh's ``ring``); ``centre`` (3,) the scale's fixed point; ``anatomy0``
    (2,) the current anatomy's scale and radius scale.

    Returns
    -------
    verts : (V, 3) mm
    bend : (K,) rad, ``L_k |w_k|`` (0 for padding slots)
    s, r : () the scale and radius-scale ratios to the current anatomy
    """
    nd = p.shape[0] - 2
    s = p[nd] / anatomy0[0]
    r = p[nd + 1] / anatomy0[1]
    window = centre + s * (pb.window - centre)
    d = window[1] - window[0]
    part_length, sample_s, kappa_max, ring_s, radial = design_rows(
        p[:nd],
        rows["length_of"],
        rows["diameter_of"],
        pb.sample_part,
        rows["sample_frac"],
        rows["ring_part"],
        rows["ring_frac"],
        rows["vertex_part"],
        rows["radial_unit"],
        pb.amask,
        nd - 1,
    )
    geo = pb._replace(
        part_length=part_length,
        sample_s=sample_s,
        kappa_max=kappa_max,
        origin=window[0],
        direction=d / safe_norm(d),
        window=window,
    )
    q, w = implicit_solution(geo, q_star, w_star, rho, segment)
    # the sweep's solutions sit at their canonical roll (study.stages.fix_roll); the fit moves
    # along eq. (4)'s flat direction freely, so the gauge is fixed again after each change
    K = w.shape[0]
    q, w = canonical_roll(q, w, jnp.where(pb.amask, p[:K], 0.0))
    verts, _ = pose_mesh(
        q, window[0], w, part_length, pb.part_actuator, rows["ring_part"], ring_s, rows["ring"], radial
    )
    bend = jnp.where(pb.amask, p[:K] * safe_norm(w, axis=-1), 0.0)
    return verts, bend, s, r


def problem_outputs(
    p, pb: Problem, rows: dict, q_star, w_star, out, wall, feet, centre, anatomy0, rho: float, segment: bool
):
    """One problem's penetration d_pj (mm^2, eq. 10 as configured) and bending terms
    ``L_k |w_k|`` (K,) at parameters ``p`` (:func:`pose_through_fit`'s arguments).

    ``out`` (V,) bool are the vertices outside at the solution, ``wall`` (V, 3) mm their
    nearest wall points and ``feet`` (V, 3) mm those points' feet on the centre line.
    """
    verts, bend, s, r = pose_through_fit(p, pb, rows, q_star, w_star, centre, anatomy0, rho, segment)
    target = centre + s * (feet - centre) + s * r * (wall - feet)
    diff = jnp.where(out[:, None], verts - target, 0.0)
    return jnp.sum(diff * diff), bend


@partial(jax.jit, static_argnames=("rho", "segment"))
def _jacobians(p, pb, rows, q, w, out, wall, feet, centre, anatomy0, rho, segment):
    def one(p, pb, rows, q, w, out, wall, feet):
        f = lambda x: problem_outputs(x, pb, rows, q, w, out, wall, feet, centre, anatomy0, rho, segment)
        return f(p), jax.jacfwd(f)(p)

    return jax.vmap(one)(p, pb, rows, q, w, out, wall, feet)


@partial(jax.jit, static_argnums=3)
def gather_problems(data, c, j, T: int) -> Problem:
    """:func:`~jaxcath.fit.problem.gather_problem` for problems (c (B,), j (B,)), one compiled
    program per shape (module level, so a second call does not recompile)."""
    return jax.vmap(gather_problem, in_axes=(None, 0, 0, None))(data, c, j, T)


_pose = jax.jit(jax.vmap(pose_mesh))


def config_rows(dp: DesignParams, meshes, c: np.ndarray) -> dict:
    """The static rows of configurations ``c`` (N,) that :func:`problem_outputs` takes (numpy)."""
    return {
        "length_of": dp.length_of[c],
        "diameter_of": dp.diameter_of[c],
        "sample_frac": dp.sample_frac[c],
        "ring_part": meshes.ring_part[c],
        "ring_frac": dp.ring_frac[c],
        "vertex_part": dp.vertex_part[c],
        "radial_unit": dp.radial_unit[c],
        "ring": meshes.ring[c],
    }


def problem_jacobians(result: SweepResult, dp: DesignParams, chunk: int, idx: np.ndarray | None = None):
    """Per problem of ``result`` (or of its problems ``idx`` (n,), in that order): parameters
    (C, NPAR), d_pj (n,), bending terms (n, K), and their Jacobians (n, NPAR), (n, K, NPAR), in
    chunks of ``chunk`` problems."""
    cfg = result.cfg
    cl = result.aorta.centerline
    dt = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    T = window_size(result.batch.length.max(), cl)
    data = make_sweep_data(result.batch, cl, T, dt)
    scene = result.aorta.scene()
    centre = jnp.asarray(scale_centre(cl), dt)
    anatomy0 = jnp.asarray([cfg.aorta.scale, cfg.aorta.radius_scale], dt)
    p_all = np.concatenate([dp.value, np.tile([cfg.aorta.scale, cfg.aorta.radius_scale], (len(dp.value), 1))], 1)
    sel = np.arange(len(result.c)) if idx is None else np.asarray(idx, np.int64)
    N, K = len(sel), result.batch.n_actuators
    pen, bend = np.zeros(N), np.zeros((N, K))
    jpen, jbend = np.zeros((N, p_all.shape[1])), np.zeros((N, K, p_all.shape[1]))
    for start in range(0, N, chunk):
        idx = np.arange(start, min(start + chunk, N))
        padded = sel[np.concatenate([idx, np.full(chunk - len(idx), idx[0])])]  # one compiled shape
        c, j = result.c[padded], result.j[padded]
        pb = gather_problems(data, jnp.asarray(c, jnp.int32), jnp.asarray(j, jnp.int32), T)
        rows = config_rows(dp, result.mesh_batch(), c)
        q, w = jnp.asarray(result.q[padded], dt), jnp.asarray(result.w[padded], dt)
        m = result.mesh_batch()
        verts, _ = _pose(
            q,
            pb.origin,
            w,
            pb.part_length,
            pb.part_actuator,
            rows["ring_part"],
            jnp.asarray(m.ring_s[c], dt),
            rows["ring"],
            jnp.asarray(m.radial[c], dt),
        )
        verts = np.asarray(verts, np.float64)
        out, wall = scene.contacts(verts, result.mesh_batch().mask[c], None, cfg.penetration.distance)
        feet = np.zeros_like(wall)
        feet[out] = wall_feet(wall[out], cl)
        (pv, bv), (jp, jb) = _jacobians(
            jnp.asarray(p_all[c], dt),
            pb,
            jax.tree.map(jnp.asarray, rows),
            q,
            w,
            jnp.asarray(out),
            jnp.asarray(wall, dt),
            jnp.asarray(feet, dt),
            centre,
            anatomy0,
            rho=float(cfg.fit.rho),
            segment=segment_distance(cfg.fit),
        )
        n = len(idx)
        pen[idx], bend[idx] = np.asarray(pv)[:n], np.asarray(bv)[:n]
        jpen[idx], jbend[idx] = np.asarray(jp)[:n], np.asarray(jb)[:n]
    return p_all, pen, bend, jpen, jbend


def sensitivities(result: SweepResult, chunk: int = 64) -> Sensitivity:
    """Gradients of every configuration's d_p, theta and score (eq. 11, its normalisers held at
    the sweep's values) with respect to every design and anatomy parameter.

    Run in float64 (``jax.config.update("jax_enable_x64", True)``; the CLI does) for gradients
    to a few digits; float32 gives about three.
    """
    t0 = time.perf_counter()
    cfg = result.cfg
    dp = design_parameters(result.batch, result.mesh_batch(), cfg.components, cfg.design)
    c = result.c
    sc = result.scores
    batch = result.batch
    # only problems with a non-zero derivative are differentiated: those in contact (the others
    # add 0 to d_p, and hold no outside vertex to move) and those at or near their
    # configuration's theta (the bending terms themselves are L_k |w_k|, known on the host)
    bend = np.where(
        batch.actuator_mask[c], batch.actuator_length[c] * np.hypot(result.w[..., 0], result.w[..., 1]), 0.0
    )
    flat = bend.reshape(len(c), -1)
    need = np.asarray(result.n_outside) > 0
    order = np.argsort(c, kind="stable")
    bounds = np.searchsorted(c[order], np.arange(batch.n_configs + 1))
    for ci in range(batch.n_configs):
        rows = order[bounds[ci] : bounds[ci + 1]]
        if len(rows):
            vals = flat[rows].max(axis=1)
            need[rows[vals >= vals.max() * (1 - 1e-6)]] = True
    sub = np.nonzero(need)[0]
    p_all, pen_s, _, jpen_s, jbend_s = problem_jacobians(result, dp, chunk, sub)
    C, NPAR = p_all.shape
    pen = np.zeros(len(c))
    jpen = np.zeros((len(c), NPAR))
    jbend = np.zeros((len(c),) + bend.shape[1:] + (NPAR,))
    pen[sub], jpen[sub], jbend[sub] = pen_s, jpen_s, jbend_s
    # d_p = sqrt(sum_j d_pj): its derivative sum_j d d_pj / (2 d_p); at d_p = 0 (no contact) 0,
    # the one-sided derivative of a minimum
    sum_pen = np.bincount(c, weights=pen, minlength=C)
    d_p = np.sqrt(sum_pen)
    g_sum = np.zeros((C, NPAR))
    np.add.at(g_sum, c, jpen)
    grad_d_p = np.where(d_p[:, None] > 0, g_sum / (2 * np.maximum(d_p, 1e-300))[:, None], 0.0)
    # theta: the maximiser of L_k |w_kj| over positions and actuators of each configuration
    theta = np.zeros(C)
    grad_theta = np.zeros((C, NPAR))
    ties = 0
    for ci in range(C):
        rows = order[bounds[ci] : bounds[ci + 1]]
        if len(rows) == 0:
            theta[ci] = np.nan
            grad_theta[ci] = np.nan
            continue
        vals = flat[rows]
        r, k = np.unravel_index(np.argmax(vals), vals.shape)
        theta[ci] = vals[r, k]
        g = jbend[rows[r], k]
        near = np.argwhere(vals >= theta[ci] * (1 - 1e-6))
        ties += int(any(not np.allclose(jbend[rows[a], b], g, rtol=1e-3, atol=1e-9) for a, b in near))
        grad_theta[ci] = g
    alpha, beta = cfg.score.alpha, cfg.score.beta
    d_ref, theta_ref = normalisers(sc)
    inv_d = 1.0 / d_ref if d_ref > 0 else 0.0
    inv_t = 1.0 / theta_ref if theta_ref > 0 else 0.0
    score = alpha * d_p * inv_d + beta * theta * inv_t
    grad_score = alpha * grad_d_p * inv_d + beta * grad_theta * inv_t
    with np.errstate(divide="ignore", invalid="ignore"):
        elasticity = np.where(score[:, None] > 0, p_all * grad_score / score[:, None], np.nan)
    names = tuple(dp.names) + ANATOMY_PARAMETERS
    present = np.concatenate([dp.present, np.ones((C, 2), bool)], axis=1)
    return Sensitivity(
        names=result.batch.names,
        parameters=names,
        units=tuple(parameter_unit(n) for n in names),
        value=p_all,
        present=present,
        d_p=d_p,
        theta=theta,
        score=score,
        d_ref=d_ref,
        theta_ref=theta_ref,
        grad_d_p=grad_d_p,
        grad_theta=grad_theta,
        grad_score=grad_score,
        elasticity_score=elasticity,
        theta_ties=ties,
        seconds=time.perf_counter() - t0,
    )
