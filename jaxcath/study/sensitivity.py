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
``2 pi L / (L + delta)`` and one derivative. Terms within :func:`tie_rtol` of theta (relative)
are *tied*: the fit does not resolve which of them is the maximum. Where tied terms have
different derivatives, theta has a kink there and the reported derivative is, per parameter,
the midpoint of the tied terms' derivatives, ``(max_i g_i + min_i g_i) / 2``: the mean of
theta's one-sided derivatives, which is what a central difference across the kink tends to
(with two tied terms it is their mean, a subgradient). ``theta_tie`` marks those
configurations, ``grad_theta_first`` keeps the first maximiser's derivative, and
``theta_ties`` counts them.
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
from .score import bending_terms, curvature, normalisers, score_of, score_partials
from .sweep import SweepResult

__all__ = [
    "ANATOMY_PARAMETERS",
    "Sensitivity",
    "ConfigRows",
    "FitPoint",
    "ScaleFrame",
    "WallContacts",
    "ProblemInputs",
    "theta_maximisers",
    "tie_rtol",
    "theta_gradient",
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
    elasticity_score : (C, NPAR) ``(p / S) dS/dp``; theta_ties : how many configurations'
    theta has tied terms with different derivatives; seconds : the gradient pass's time;
    theta_tie : (C,) bool those configurations (``grad_theta`` there is the midpoint of the tied
    terms' derivatives, see the module docstring); grad_theta_first : (C, NPAR) the first
    maximiser's derivative (``grad_theta`` elsewhere); theta_tie_rtol : the relative tie
    tolerance (:func:`tie_rtol`).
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
    theta_tie: np.ndarray | None = None
    grad_theta_first: np.ndarray | None = None
    theta_tie_rtol: float = 0.0


class ConfigRows(NamedTuple):
    """One configuration's static rows (:func:`~jaxcath.catheter.params.design_rows`'
    arguments and the mesh's ``ring``; numpy from :func:`config_rows`, jax arrays inside the
    compiled programs; a leading problem axis when batched)."""

    length_of: np.ndarray
    diameter_of: np.ndarray
    sample_frac: np.ndarray
    ring_part: np.ndarray
    ring_frac: np.ndarray
    vertex_part: np.ndarray
    radial_unit: np.ndarray
    ring: np.ndarray


class FitPoint(NamedTuple):
    """The sweep's solution of one problem: q (4,) and w (K, 2) 1/mm."""

    q: jax.Array
    w: jax.Array


class ScaleFrame(NamedTuple):
    """What the anatomy's parameters act on, shared by all problems: ``centre`` (3,) mm the
    scale's fixed point, ``current`` (2,) the current anatomy's scale and radius scale."""

    centre: jax.Array
    current: jax.Array


class WallContacts(NamedTuple):
    """One problem's contacts at the solution: ``out`` (V,) bool the vertices outside,
    ``wall`` (V, 3) mm their nearest wall points, ``feet`` (V, 3) mm those points' feet on the
    centre line."""

    out: jax.Array
    wall: jax.Array
    feet: jax.Array


class ProblemInputs(NamedTuple):
    """One problem's traced inputs (a leading problem axis when batched): parameters ``p``
    (NPAR,), the problem ``pb`` as the sweep solved it, its configuration's ``rows`` and its
    solution ``fit``."""

    p: jax.Array
    pb: Problem
    rows: ConfigRows
    fit: FitPoint


def pose_through_fit(p, pb: Problem, rows: ConfigRows, fit: FitPoint, frame: ScaleFrame, rho: float, segment: bool):
    """The posed mesh of one problem at parameters ``p`` (NPAR,) (the design's, then
    ``aorta.scale``, ``aorta.radius_scale``), through the fit's implicit derivative.

    ``pb`` is the problem as the sweep solved it (its window in the current anatomy's frame);
    ``rows`` its configuration's static rows; ``fit`` the sweep's solution; ``frame`` the
    scale's fixed point and the current anatomy's scales.

    Returns
    -------
    verts : (V, 3) mm
    bend : (K,) rad, :func:`~jaxcath.study.score.bending_terms` ``L_k |w_k|`` (0 for padding)
    s, r : () the scale and radius-scale ratios to the current anatomy
    """
    nd = p.shape[0] - 2
    centre = frame.centre
    s = p[nd] / frame.current[0]
    r = p[nd + 1] / frame.current[1]
    window = centre + s * (pb.window - centre)
    d = window[1] - window[0]
    part_length, sample_s, kappa_max, ring_s, radial = design_rows(
        p[:nd],
        rows.length_of,
        rows.diameter_of,
        pb.chain.sample_part,
        rows.sample_frac,
        rows.ring_part,
        rows.ring_frac,
        rows.vertex_part,
        rows.radial_unit,
        pb.amask,
        nd - 1,
    )
    geo = pb._replace(
        chain=pb.chain._replace(part_length=part_length, sample_s=sample_s),
        kappa_max=kappa_max,
        origin=window[0],
        direction=d / safe_norm(d),
        window=window,
    )
    q, w = implicit_solution(geo, fit.q, fit.w, rho, segment)
    # the sweep's solutions sit at their canonical roll (study.stages.fix_roll); the fit moves
    # along eq. (4)'s flat direction freely, so the gauge is fixed again after each change
    K = w.shape[0]
    q, w = canonical_roll(q, w, jnp.where(pb.amask, p[:K], 0.0))
    verts, _ = pose_mesh(
        q, window[0], w, part_length, pb.chain.part_actuator, rows.ring_part, ring_s, rows.ring, radial
    )
    bend = bending_terms(p[:K], curvature(w), pb.amask)
    return verts, bend, s, r


def problem_outputs(x: ProblemInputs, contacts: WallContacts, frame: ScaleFrame, rho: float, segment: bool):
    """One problem's penetration d_pj (mm^2, eq. 10 as configured) and bending terms
    ``L_k |w_k|`` (K,) at parameters ``x.p`` (:func:`pose_through_fit`), its contacts at the
    solution held fixed."""
    verts, bend, s, r = pose_through_fit(x.p, x.pb, x.rows, x.fit, frame, rho, segment)
    centre, feet = frame.centre, contacts.feet
    target = centre + s * (feet - centre) + s * r * (contacts.wall - feet)
    diff = jnp.where(contacts.out[:, None], verts - target, 0.0)
    return jnp.sum(diff * diff), bend


@partial(jax.jit, static_argnames=("rho", "segment"))
def _jacobians(x: ProblemInputs, contacts: WallContacts, frame: ScaleFrame, rho: float, segment: bool):
    """:func:`problem_outputs` and its Jacobian in ``p`` for a batch of problems (leading axis
    of ``x`` and ``contacts``)."""

    def one(x, contacts):
        f = lambda p: problem_outputs(x._replace(p=p), contacts, frame, rho, segment)
        return f(x.p), jax.jacfwd(f)(x.p)

    return jax.vmap(one)(x, contacts)


@partial(jax.jit, static_argnums=3)
def gather_problems(data, c, j, T: int) -> Problem:
    """:func:`~jaxcath.fit.problem.gather_problem` for problems (c (B,), j (B,)), one compiled
    program per shape (module level, so a second call does not recompile)."""
    return jax.vmap(gather_problem, in_axes=(None, 0, 0, None))(data, c, j, T)


_pose = jax.jit(jax.vmap(pose_mesh))


def config_rows(dp: DesignParams, meshes, c: np.ndarray) -> ConfigRows:
    """The static rows of configurations ``c`` (N,) that :func:`problem_outputs` takes (numpy)."""
    return ConfigRows(
        length_of=dp.length_of[c],
        diameter_of=dp.diameter_of[c],
        sample_frac=dp.sample_frac[c],
        ring_part=meshes.ring_part[c],
        ring_frac=dp.ring_frac[c],
        vertex_part=dp.vertex_part[c],
        radial_unit=dp.radial_unit[c],
        ring=meshes.ring[c],
    )


def theta_maximisers(bend: np.ndarray, c: np.ndarray, C: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta per configuration and where it is attained: the first maximum of the bending terms
    over the configuration's problems (in problem order) and actuators.

    Parameters
    ----------
    bend : (N, K) float, rad
        :func:`~jaxcath.study.score.bending_terms` per problem.
    c : (N,) int
        Configuration of each problem.
    C : int
        Number of configurations.

    Returns
    -------
    theta : (C,) rad, NaN for a configuration without positions (NaN where a term is NaN)
    problem : (C,) int, the maximiser's problem (-1 without positions)
    actuator : (C,) int, its actuator slot (-1 without positions)
    """
    N = len(c)
    row_max = bend.max(axis=1)
    theta = np.full(C, -np.inf)
    with np.errstate(invalid="ignore"):  # NaN propagates, as np.argmax's first NaN
        np.maximum.at(theta, c, row_max)
    theta_c = theta[c]
    hit = (row_max == theta_c) | (np.isnan(row_max) & np.isnan(theta_c))
    problem = np.full(C, N)
    np.minimum.at(problem, c[hit], np.nonzero(hit)[0])
    empty = problem == N
    theta[empty] = np.nan
    problem[empty] = -1
    actuator = np.full(C, -1)
    actuator[~empty] = np.argmax(bend[problem[~empty]], axis=1)
    return theta, problem, actuator


def tie_rtol(fit) -> float:
    """The relative tolerance within which a bending term ties with theta: ``fit.ftol``, and at
    least 64 units in the last place of the fit's float type (``fit.dtype``).

    Why ``ftol``: a fit stops as converged once its last step predicts a relative decrease of the
    objective below ``ftol``, so where it stops along the remaining step is settled no finer
    than that, and the bending terms L_k |w_k| of its solution move by about that much when the
    fit goes on (docs/gradients.md: theta of the default study's configurations under the
    default and the raised 6 x 3 iteration counts). Two terms closer than that are ordered by
    where the fit stopped, not by the design. The float floor is for a very small ``ftol``:
    below a few dozen ulps the order is rounding.
    """
    return max(float(fit.ftol), 64 * float(np.finfo(fit.array_dtype).eps))


def theta_gradient(
    bend: np.ndarray, jbend: np.ndarray, c: np.ndarray, theta: np.ndarray, at: np.ndarray, k_at: np.ndarray, rtol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta's derivative per configuration, a midpoint at ties.

    Parameters
    ----------
    bend : (N, K) rad, the bending terms per problem; jbend : (N, K, NPAR) their derivatives
    (only those of the terms within ``rtol`` of theta are read); c : (N,) configuration of each
    problem; theta, at, k_at : (C,) :func:`theta_maximisers`; rtol : the relative tie tolerance
    (:func:`tie_rtol`).

    Returns
    -------
    grad : (C, NPAR) the first maximiser's derivative, or at a tie, per parameter, the midpoint
    ``(max + min) / 2`` of the tied terms' derivatives (NaN without positions)
    first : (C, NPAR) the first maximiser's derivative
    tie : (C,) bool, a term within ``rtol`` of theta has another derivative (relative 1e-3)
    """
    C, NPAR = len(theta), jbend.shape[-1]
    near = bend >= theta[c][:, None] * (1 - rtol)  # (N, K); NaN terms never
    posed = at >= 0
    first = np.full((C, NPAR), np.nan)
    first[posed] = jbend[at[posed], k_at[posed]]
    other = ~np.all(np.isclose(jbend, first[c][:, None, :], rtol=1e-3, atol=1e-9), axis=-1)
    tie = (np.bincount(c, weights=(near & other).any(axis=1), minlength=C) > 0) & posed
    hi, lo = np.full((C, NPAR), -np.inf), np.full((C, NPAR), np.inf)
    np.maximum.at(hi, c, np.where(near[..., None], jbend, -np.inf).max(axis=1))
    np.minimum.at(lo, c, np.where(near[..., None], jbend, np.inf).min(axis=1))
    grad = np.where(tie[:, None], 0.5 * (hi + lo), first)
    return grad, first, tie


def problem_jacobians(result: SweepResult, dp: DesignParams, chunk: int, idx: np.ndarray | None = None):
    """Per problem of ``result`` (or of its problems ``idx`` (n,), in that order): parameters
    (C, NPAR), d_pj (n,), bending terms (n, K), and their Jacobians (n, NPAR), (n, K, NPAR), in
    chunks of ``chunk`` problems."""
    cfg = result.cfg
    cl = result.aorta.centerline
    dt = jnp.float64 if jax.config.read("jax_enable_x64") else jnp.float32
    T = window_size(result.batch.length.max(), cl)
    data = make_sweep_data(result.batch, cl, T, dt)
    scene = result.aorta.scene()
    frame = ScaleFrame(jnp.asarray(scale_centre(cl), dt), jnp.asarray([cfg.aorta.scale, cfg.aorta.radius_scale], dt))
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
            pb.chain.part_length,
            pb.chain.part_actuator,
            rows.ring_part,
            jnp.asarray(m.ring_s[c], dt),
            rows.ring,
            jnp.asarray(m.radial[c], dt),
        )
        verts = np.asarray(verts, np.float64)
        out, wall = scene.contacts(verts, result.mesh_batch().mask[c], None, cfg.penetration.distance)
        feet = np.zeros_like(wall)
        feet[out] = wall_feet(wall[out], cl)
        x = ProblemInputs(jnp.asarray(p_all[c], dt), pb, jax.tree.map(jnp.asarray, rows), FitPoint(q, w))
        contacts = WallContacts(jnp.asarray(out), jnp.asarray(wall, dt), jnp.asarray(feet, dt))
        (pv, bv), (jp, jb) = _jacobians(x, contacts, frame, rho=float(cfg.fit.rho), segment=segment_distance(cfg.fit))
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
    bend = np.asarray(bending_terms(batch.actuator_length[c], curvature(result.w), batch.actuator_mask[c]))  # (N, K)
    theta, at, k_at = theta_maximisers(bend, c, batch.n_configs)
    rtol = tie_rtol(cfg.fit)
    near = bend >= theta[c][:, None] * (1 - rtol)  # (N, K): at or tied with theta
    need = (np.asarray(result.n_outside) > 0) | near.any(axis=1)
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
    # theta's derivative: that of its maximiser (problem, actuator), or where a term tied with
    # theta has another derivative, the midpoint of the tied terms' (theta_gradient)
    grad_theta, grad_first, tie = theta_gradient(bend, jbend, c, theta, at, k_at, rtol)
    ties = int(tie.sum())
    # eq. (11) with the sweep's normalisers, and its gradient by the chain rule through it
    alpha, beta = cfg.score.alpha, cfg.score.beta
    d_ref, theta_ref = normalisers(sc)
    score = np.asarray(score_of(d_p, theta, d_ref, theta_ref, alpha, beta))
    ds_dd, ds_dtheta = score_partials(d_p, theta, d_ref, theta_ref, alpha, beta)
    grad_score = ds_dd[:, None] * grad_d_p + ds_dtheta[:, None] * grad_theta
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
        theta_tie=tie,
        grad_theta_first=grad_first,
        theta_tie_rtol=rtol,
    )
