"""Continuous design: actuator lengths optimised per topology, beyond the 10 mm grid.

For each topology (the letters of a name: ``mvif``, ``mmvif``, ``vmif``, ``mvmif``, ...) the
actuator lengths are optimised from ``optimize.starts`` starts (its best grid designs, then
spread-out lengths), all topologies and starts in one batch:

    J(L) = alpha d_p(L) / d_ref + beta theta(L) / theta_ref           (eq. 11, fixed normalisers)

with d_ref and theta_ref the grid sweep's maxima (eq. 11 normalises over the set being ranked,
which is not a fixed objective while the set moves). While optimising, d_p is the smooth
surrogate ``sqrt(sum_j sum_v softplus(k sdf)^2 / k^2)`` on the narrow-band signed distance
(:mod:`jaxcath.fields.sdf`) and theta a LogSumExp maximum over positions and actuators. Each
step re-solves every problem (the batched fit, from its geometric and neighbour starts) and
differentiates through the solution by implicit differentiation
(:func:`~jaxcath.study.sensitivity.pose_through_fit`); the lengths then take a projected Adam
step (optax): clipped to the design's length range and moved back inside the intrusion rule.

Why Adam and not L-BFGS: every step's objective comes from a fresh batched fit whose start
selection and correspondences change discretely, so the objective is only piecewise smooth
and slightly noisy; L-BFGS's curvature pairs and line search assume a smooth deterministic
function and stall on such steps, whereas Adam's per-coordinate step size (in mm, through
``learning_rate``) is robust to both and projection after each step is exact for a box.

The optimisation's fits may use another fit than the user's (``gradient_fit``: the command
passes the point-to-segment fit without the point-to-point polish, whose solution is a staircase
in the design). The grid sweep and the re-evaluation do not: each is exactly ``jaxcath sweep``
with the user's configuration (:func:`~.sweep.run_sweep` per patient: the same fit with its
polish, the same eq. (10), the design space's padding and size classes, which ``design.only``
does not change). The best iterate of each start (by the surrogate) is rounded to 0.1 mm and
re-evaluated so beside its topology's best grid design; a design that comes out worse than the
grid's is reported as such and the grid design stays the answer.
"""

from __future__ import annotations

import dataclasses
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..anatomy.aorta import Aorta
from ..anatomy.transform import scale_centre
from ..catheter.design import Configuration, make_configuration
from ..catheter.mesh import pack_meshes
from ..catheter.params import design_parameters
from ..config import FitConfig, SweepConfig
from ..errors import JaxcathError
from ..fields.sdf import SdfGrid, build_sdf, sdf_penetration
from ..fit.problem import window_size
from ..runtime import timed
from .fitting import fit_problems
from .score import normalisers, score_of, score_partials
from .sensitivity import (
    FitPoint,
    ProblemInputs,
    ScaleFrame,
    config_rows,
    gather_problems,
    pose_through_fit,
    segment_distance,
)
from .stages import auto_size_classes, build_problems, design_space_pads, fix_roll, make_solver
from .sweep import run_sweep

__all__ = [
    "topology",
    "design_named",
    "project_lengths",
    "Trace",
    "optimize_lengths",
    "exact_objective",
    "OptimizeRun",
    "starting_lengths",
    "exact_sweeps",
    "re_evaluation_line",
    "run_optimize",
]


def topology(name: str) -> str:
    """The letters of a configuration name (``mvmif-20-10`` -> ``mvmif``)."""
    return name.split("-", 1)[0]


def _split(top: str) -> tuple[int, int]:
    """Actuators proximal and distal to the valve."""
    head, tail = top.split("v", 1)
    return len(head), tail.count("m")


def design_named(top: str, lengths, cfg: SweepConfig) -> Configuration:
    """The configuration of topology ``top`` with actuator lengths (mm, rounded to 0.1 mm)."""
    n_p, n_d = _split(top)
    lengths = [round(float(x), 1) for x in lengths]
    return make_configuration(2 if n_d else 1, tuple(lengths[:n_p]), tuple(lengths[n_p:]), cfg.components)


def project_lengths(top: str, lengths: np.ndarray, cfg: SweepConfig, margin_mm: float = 0.2) -> np.ndarray:
    """Lengths (n,) mm moved into the design: each within the length range, and the part
    distal to the valve shorter than ``design.intrusion_limit_mm`` by ``margin_mm`` (the
    distal actuators shortened equally, then clipped)."""
    d = cfg.design
    x = np.clip(np.asarray(lengths, float), d.length_min_mm, d.length_max_mm)
    n_p, n_d = _split(top)
    if n_d:
        fixed = design_named(top, np.concatenate([x[:n_p], np.full(n_d, d.length_min_mm)]), cfg).distal_length_mm
        room = d.intrusion_limit_mm - margin_mm - (fixed - n_d * d.length_min_mm)
        for _ in range(n_d + 1):  # equal shortening, re-spread where one hits the minimum
            excess = x[n_p:].sum() - room
            if excess <= 0:
                break
            free = x[n_p:] > d.length_min_mm + 1e-9
            x[n_p:] = np.where(free, x[n_p:] - excess / max(int(free.sum()), 1), x[n_p:])
            x[n_p:] = np.clip(x[n_p:], d.length_min_mm, d.length_max_mm)
    return x


class Trace(NamedTuple):
    """One optimisation run per (topology, start): ``topology`` (S,) str, ``start_name`` (S,) the
    start's name, ``lengths`` (steps + 1, S, K) mm (NaN beyond a topology's actuators),
    ``objective`` (steps + 1, S) the surrogate J (aggregated over patients) at each iterate,
    ``best`` (S, K) mm the best iterate of each, ``seconds`` in all and ``fit_seconds`` of them
    in the fits (problems, solves, neighbour passes; the rest is the implicit Jacobians)."""

    topology: np.ndarray
    start_name: np.ndarray
    lengths: np.ndarray
    objective: np.ndarray
    best: np.ndarray
    seconds: float
    fit_seconds: float = 0.0


@partial(jax.jit, static_argnames=("rho", "segment", "K", "sharpness"))
def _pen_bend_jac(
    x: ProblemInputs, mask, sdf: SdfGrid, frame: ScaleFrame, rho: float, segment: bool, K: int, sharpness: float
):
    """Per problem (leading axis of ``x`` and ``mask`` (B, V) the mesh's real vertices): the
    smooth penetration and the bending terms, and their Jacobians with respect to the actuator
    lengths p[:K]."""

    def one(x, mask):
        def f(lengths):
            verts, bend, _, _ = pose_through_fit(x.p.at[:K].set(lengths), x.pb, x.rows, x.fit, frame, rho, segment)
            return sdf_penetration(sdf.values, sdf.origin, sdf.spacing, verts, mask, sharpness), bend

        return f(x.p[:K]), jax.jacfwd(f)(x.p[:K])

    return jax.vmap(one)(x, mask)


def _lse(x: np.ndarray, t: float) -> tuple[float, np.ndarray]:
    """Smooth maximum ``t log sum exp(x / t)`` and its weights (softmax)."""
    m = np.max(x)
    e = np.exp((x - m) / t)
    return float(m + t * np.log(e.sum())), e / e.sum()


def _surrogate(cfg: SweepConfig, aortas: list[Aorta], sdfs, refs, configs, pads, chunk: int = 128):
    """J per configuration and patient (C, P), dJ/dL (C, P, K) at ``configs`` and the seconds
    spent fitting (every problem re-solved from its geometric and neighbour starts)."""
    t_fit = time.perf_counter()
    K = cfg.design.max_actuators
    problems = build_problems(cfg, aortas, configs, n_points=pads["P"], window=pads["T"])
    solver = make_solver(cfg, problems)
    fits = fit_problems(cfg, problems, solver)
    best = fix_roll(problems, fits.best)
    t_fit = time.perf_counter() - t_fit
    meshes = pack_meshes(configs, cfg.optimize.mesh_resolution_mm, n_vertices=pads["V"], n_rings=pads["R"])
    dp = design_parameters(problems.batch, meshes, cfg.components, cfg.design)
    dt = problems.dtype
    C, Pn = len(configs), len(aortas)
    J = np.full((C, Pn), np.nan)
    G = np.zeros((C, Pn, K))
    for pi, (a, sdf) in enumerate(zip(aortas, sdfs)):
        idx_p = np.nonzero(problems.patient == pi)[0]
        N = len(idx_p)
        pen, bend = np.zeros(N), np.zeros((N, K))
        jp, jb = np.zeros((N, K)), np.zeros((N, K, K))
        frame = ScaleFrame(jnp.asarray(scale_centre(a.centerline), dt), jnp.ones(2, dt))
        grid = sdf._replace(origin=jnp.asarray(sdf.origin, dt), values=jnp.asarray(sdf.values))
        for s0 in range(0, N, chunk):
            sel = idx_p[s0 : s0 + chunk]
            padded = np.concatenate([sel, np.full(chunk - len(sel), sel[0])])
            c = problems.c[padded]
            pb = gather_problems(
                problems.data, jnp.asarray(c, jnp.int32), jnp.asarray(problems.jg[padded], jnp.int32), problems.window
            )
            rows = jax.tree.map(jnp.asarray, config_rows(dp, meshes, c))
            p_all = np.concatenate([dp.value[c], np.ones((chunk, 2))], axis=1)
            fit = FitPoint(jnp.asarray(best.q[padded], dt), jnp.asarray(best.w[padded], dt))
            (pv, bv), (jpv, jbv) = _pen_bend_jac(
                ProblemInputs(jnp.asarray(p_all, dt), pb, rows, fit),
                jnp.asarray(meshes.mask[c]),
                grid,
                frame,
                rho=float(cfg.fit.rho),
                segment=segment_distance(cfg.fit),
                K=K,
                sharpness=float(cfg.optimize.sharpness),
            )
            n = len(sel)
            r = slice(s0, s0 + n)
            pen[r], bend[r], jp[r], jb[r] = (np.asarray(x)[:n] for x in (pv, bv, jpv, jbv))
        cp = problems.c[idx_p]
        d, t = np.full(C, np.nan), np.full(C, np.nan)
        g_d, g_t = np.zeros((C, K)), np.zeros((C, K))
        for ci in range(C):
            m = cp == ci
            if not m.any():
                continue
            # a tiny floor keeps sqrt differentiable where nothing touches
            d[ci] = np.sqrt(pen[m].sum() + 1e-6)
            g_d[ci] = jp[m].sum(axis=0) / (2 * d[ci])
            amask = problems.batch.actuator_mask[ci]
            # theta's smooth surrogate: a LogSumExp maximum of the bending terms
            t[ci], wts = _lse(bend[m][:, amask].ravel(), cfg.optimize.smooth_max)
            g_t[ci] = np.einsum("n,nk->k", wts, jb[m][:, amask].reshape(-1, K))
        d_ref, t_ref = refs[pi]
        a, b = cfg.score.alpha, cfg.score.beta
        posed = ~np.isnan(d)
        J[posed, pi] = score_of(d[posed], t[posed], d_ref, t_ref, a, b)
        ds_dd, ds_dt = score_partials(d[posed], t[posed], d_ref, t_ref, a, b)
        G[posed, pi] = ds_dd[:, None] * g_d[posed] + ds_dt[:, None] * g_t[posed]
    return J, G, t_fit


def _aggregate(J: np.ndarray, G: np.ndarray, how: str, t: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Over patients (axis 1): the mean, or the smooth worst case (LogSumExp, temperature t)."""
    if J.shape[1] == 1:
        return J[:, 0], G[:, 0]
    if how == "mean":
        return J.mean(axis=1), G.mean(axis=1)
    vals, grads = [], []
    for j, g in zip(J, G):
        v, w = _lse(j, t)
        vals.append(v)
        grads.append(w @ g)
    return np.array(vals), np.array(grads)


def optimize_lengths(
    cfg: SweepConfig, aortas: list[Aorta], starts: dict[str, list[np.ndarray]], refs, log=None
) -> Trace:
    """Optimise the actuator lengths of every (topology, start) at once.

    Parameters
    ----------
    cfg : SweepConfig
    aortas : list of Aorta
        The patients (one for a single anatomy).
    starts : dict
        Per topology, its starting lengths (each (n,) mm).
    refs : list of (float, float)
        Per patient, eq. (11)'s d_ref (mm) and theta_ref (rad) from the grid sweep.
    log : callable, optional
        Gets one line per step.
    """
    import optax

    t0 = time.perf_counter()
    K = cfg.design.max_actuators
    tops = [t for t, xs in starts.items() for _ in xs]
    n_act = np.array([sum(_split(t)) for t in tops])
    x = np.full((len(tops), K), np.nan)
    for i, xs in enumerate(v for vs in starts.values() for v in vs):
        x[i, : n_act[i]] = project_lengths(tops[i], xs, cfg)
    start_names = np.array([design_named(t, x[i, : n_act[i]], cfg).name for i, t in enumerate(tops)])
    sdfs = [build_sdf(a.vertices, a.faces, end_faces=a.end_faces) for a in aortas]
    # every step the same shapes (the design space's longest member, at the surrogate's mesh)
    pads = design_space_pads(cfg, cfg.optimize.mesh_resolution_mm)._asdict()  # with T, the window, below
    pads["T"] = window_size(float(pads["L"]), [a.centerline for a in aortas])
    steps = cfg.optimize.steps
    sched = optax.cosine_decay_schedule(cfg.optimize.learning_rate, steps, alpha=0.1)
    opt = optax.adam(sched)
    live = ~np.isnan(x)
    state = opt.init(jnp.asarray(np.nan_to_num(x)))
    hist_x, hist_j = [], []
    fit_s = 0.0
    for step in range(steps + 1):
        configs = [design_named(t, x[i, : n_act[i]], cfg) for i, t in enumerate(tops)]
        J, G, s_fit = _surrogate(cfg, aortas, sdfs, refs, configs, pads)
        fit_s += s_fit
        j, g = _aggregate(J, G, cfg.optimize.aggregate)
        hist_x.append(x.copy())
        hist_j.append(j)
        if log is not None:
            log(f"step {step}/{steps}: objective " + ", ".join(f"{v:.4f}" for v in j))
        if step == steps:
            break
        g = np.where(live, np.nan_to_num(g), 0.0)
        upd, state = opt.update(jnp.asarray(g), state)
        x_new = np.nan_to_num(x) + np.asarray(upd)
        for i, t in enumerate(tops):
            x_new[i, : n_act[i]] = project_lengths(t, x_new[i, : n_act[i]], cfg)
        x = np.where(live, x_new, np.nan)
    hx, hj = np.stack(hist_x), np.stack(hist_j)
    pick = np.argmin(np.where(np.isfinite(hj), hj, np.inf), axis=0)
    best = hx[pick, np.arange(len(tops))]
    return Trace(np.array(tops), start_names, hx, hj, best, time.perf_counter() - t0, fit_s)


def exact_objective(results, refs, alpha: float, beta: float, how: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (11) with fixed normalisers from exact-pipeline results (one SweepResult per
    patient, the same configurations): objective (C,), d_p (C, P), theta (C, P) (the
    objective aggregated over patients by ``how``; NaN where a fit failed)."""
    d = np.stack([np.where(r.scores.ranked, r.scores.d_p, np.nan) for r in results], axis=1)
    t = np.stack([np.where(r.scores.ranked, r.scores.theta, np.nan) for r in results], axis=1)
    dr = np.array([x[0] for x in refs])
    tr = np.array([x[1] for x in refs])
    obj = np.asarray(score_of(d, t, dr, tr, alpha, beta))  # numpy in, numpy out: typed for both
    agg = obj.mean(axis=1) if how == "mean" else obj.max(axis=1)
    return agg, d, t


class OptimizeRun(NamedTuple):
    """What ``jaxcath optimize`` found: ``grid`` (the grid sweep's results, one per patient),
    ``refs`` per patient (d_ref mm, theta_ref rad), ``trace`` (:class:`Trace`), ``rows`` (one
    dict per topology, :data:`~jaxcath.commands.optimize.OPTIMIZED_COLUMNS`), ``grid_objective``
    and ``final_objective`` per topology (exact), ``timings_s``, and ``re_evaluation``: one line
    saying how the grid and the answers were evaluated (:func:`re_evaluation_line`)."""

    grid: list
    refs: list
    trace: Trace
    rows: list
    grid_objective: dict
    final_objective: dict
    timings_s: dict
    re_evaluation: str = ""


def starting_lengths(names: np.ndarray, objective: np.ndarray, cfg: SweepConfig) -> dict[str, list[np.ndarray]]:
    """Per topology: its best grid designs, then spread-out lengths (the middle of the range
    and, with more starts, evenly spread quantiles), ``optimize.starts`` in all."""
    d = cfg.design
    out: dict[str, list[np.ndarray]] = {}
    order = np.argsort(np.where(np.isfinite(objective), objective, np.inf), kind="stable")
    for i in order:
        top = topology(str(names[i]))
        lengths = np.array([float(x) for x in str(names[i]).split("-")[1:]])
        xs = out.setdefault(top, [])
        n_grid = max(1, cfg.optimize.starts - 1)
        if len(xs) < n_grid and np.isfinite(objective[i]):
            xs.append(lengths)
    for top, xs in out.items():
        n = sum(_split(top))
        k = 0
        while len(xs) < cfg.optimize.starts:
            f = (0.5 + 0.37 * k) % 1.0  # 0.5, 0.87, 0.24, ...: spread, never the same twice
            xs.append(np.full(n, d.length_min_mm + f * (d.length_max_mm - d.length_min_mm)))
            k += 1
    return out


def exact_sweeps(cfg: SweepConfig, aortas: list[Aorta], only: str = "", log=None) -> list:
    """One SweepResult per patient: ``jaxcath sweep`` of ``cfg`` (``design.only=only`` if given)
    as the command runs it (:func:`~.sweep.run_sweep`), so a design's d_p and theta are a plain
    sweep's (the same bits under :func:`jaxcath.runtime.setup`'s XLA flags; without them the
    canonical-roll step rounds some poses by batch size: float32's last digits)."""
    if only:
        cfg = dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, only=only))
    return [run_sweep(cfg, a, log=log) for a in aortas]


def re_evaluation_line(cfg: SweepConfig, gradient_fit: FitConfig | None = None) -> str:
    """How the answers were evaluated (for the log, manifest and ``config.toml``): ``cfg``'s
    settings that decide d_p and theta, and the fit settings ``gradient_fit`` changes."""
    f = cfg.fit
    keys = ("distance", "polish_iterations", "iterations", "outer_iterations", "neighbour_passes", "dtype")
    size = f.size_classes or auto_size_classes(cfg)
    line = (
        "re-evaluated as `jaxcath sweep` would: "
        + " ".join(f"fit.{k}={getattr(f, k)}" for k in keys)
        + f" penetration.distance={cfg.penetration.distance} design.mesh_resolution_mm="
        f"{cfg.design.mesh_resolution_mm}, padded to the design space ({size} size "
        f"class{'es' if size > 1 else ''}; design.only changes neither)"
    )
    if gradient_fit is not None:
        diff = [k.name for k in dataclasses.fields(f) if getattr(gradient_fit, k.name) != getattr(f, k.name)]
        if diff:
            line += "; the optimisation's fits: " + " ".join(f"fit.{k}={getattr(gradient_fit, k)}" for k in diff)
    return line


def run_optimize(
    cfg: SweepConfig, aortas: list[Aorta], log=print, gradient_fit: FitConfig | None = None
) -> OptimizeRun:
    """The grid sweep, the continuous optimisation of every topology, and the exact
    re-evaluation of the optimised designs beside each topology's best grid design.

    Parameters
    ----------
    cfg : SweepConfig
        The user's configuration: the grid sweep and the re-evaluation are ``jaxcath sweep``
        of it (:func:`exact_sweeps`), so the reported d_p and theta are a plain sweep's.
    aortas : list of Aorta
        The patients (one for a single anatomy).
    log : callable, optional
        Gets the progress lines and the :func:`re_evaluation_line`.
    gradient_fit : FitConfig, optional
        The fit the optimisation's surrogate and its implicit gradients use (default
        ``cfg.fit``; ``jaxcath optimize`` passes the point-to-segment fit without the polish).
    """
    t0 = time.perf_counter()
    timings = {}
    ocfg = cfg if gradient_fit is None else dataclasses.replace(cfg, fit=gradient_fit)
    line = re_evaluation_line(cfg, gradient_fit)
    if log is not None:
        log(line)
    with timed(timings, "grid_sweep"):
        grid = exact_sweeps(cfg, aortas, log=log)
    refs = [normalisers(r.scores) for r in grid]
    for r in grid:
        if not r.scores.ranked.any():
            raise JaxcathError(
                f"{r.aorta.name}: no configuration of the grid sweep is ranked, so eq. (11) has no "
                "normalisers to optimise against; check the fits (scores.csv's note column)"
            )
    a, b, how = cfg.score.alpha, cfg.score.beta, cfg.optimize.aggregate
    g_obj, g_d, g_t = exact_objective(grid, refs, a, b, how)
    names = np.asarray(grid[0].batch.names).astype(str)
    starts = starting_lengths(names, g_obj, cfg)
    with timed(timings, "optimize"):
        trace = optimize_lengths(ocfg, aortas, starts, refs, log=log)
    timings["optimize_fit"] = trace.fit_seconds
    # every start's best iterate (rounded to 0.1 mm, as named), as `jaxcath sweep` gives it
    with timed(timings, "re_evaluate"):
        cand = [design_named(t, x[~np.isnan(x)], cfg) for t, x in zip(trace.topology, trace.best)]
        exact = exact_sweeps(cfg, aortas, only=",".join(dict.fromkeys(c.name for c in cand)))
    e_obj, e_d, e_t = exact_objective(exact, refs, a, b, how)
    e_names = np.asarray(exact[0].batch.names).astype(str)

    def at(obj, d, t, i):  # the patient that sets the objective (worst) or the mean
        if how == "mean":
            return float(np.mean(d[i])), float(np.mean(t[i]))
        per = score_of(d[i], t[i], np.array([x[0] for x in refs]), np.array([x[1] for x in refs]), a, b)
        k = int(np.nanargmax(per)) if np.isfinite(per).any() else 0
        return float(d[i, k]), float(t[i, k])

    rows, grid_objective, final_objective = [], {}, {}
    for top in dict.fromkeys(trace.topology.tolist()):
        gi = [i for i, n in enumerate(names) if topology(n) == top and np.isfinite(g_obj[i])]
        gbest = min(gi, key=lambda i: g_obj[i]) if gi else None
        ei = [i for i, n in enumerate(e_names) if topology(n) == top and np.isfinite(e_obj[i])]
        ebest = min(ei, key=lambda i: e_obj[i]) if ei else None
        grid_objective[top] = g_obj[gbest] if gbest is not None else np.nan
        final_objective[top] = e_obj[ebest] if ebest is not None else np.nan
        gd, gt = at(g_obj, g_d, g_t, gbest) if gbest is not None else (np.nan, np.nan)
        if ebest is None:
            ed = et = eo = np.nan
            name, lengths, note = "", "", "no optimised design could be evaluated; the grid design stays the answer"
        else:
            ed, et = at(e_obj, e_d, e_t, ebest)
            eo = e_obj[ebest]
            name = e_names[ebest]
            lengths = "-".join(name.split("-")[1:])
            # the same design in another batch may differ in float32's last digits (exact_sweeps)
            tol = 1e-4 * abs(g_obj[gbest]) if gbest is not None else 0.0
            if gbest is not None and name == names[gbest]:
                note = "the optimisation came back to the best grid design"
            elif gbest is None or eo < g_obj[gbest] - tol:
                note = "better than the grid"
            elif eo <= g_obj[gbest] + tol:
                note = "no better than the grid: the same objective"
            else:
                note = "worse than the grid design after exact re-evaluation; the grid design stays the answer"
        note += " (d_p, theta as `jaxcath sweep` gives them)" if ebest is not None else ""
        rows.append(
            {
                "topology": top,
                "name": name,
                "lengths_mm": lengths,
                "d_p": ed,
                "theta_rad": et,
                "objective": eo,
                "grid_name": names[gbest] if gbest is not None else "",
                "grid_d_p": gd,
                "grid_theta_rad": gt,
                "grid_objective": grid_objective[top],
                "note": note,
            }
        )
    timings["total"] = time.perf_counter() - t0
    return OptimizeRun(grid, refs, trace, rows, grid_objective, final_objective, timings, line)
