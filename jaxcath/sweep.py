"""The design study end to end: fit every (configuration, position), penetration, score.

:func:`run_sweep` stacks every configuration x aorta position x initial guess into lanes and
solves them with one compiled program (:class:`~jaxcath.fit.LaneSolver`), in chunks, then
poses every catheter mesh in JAX, tests it against the aorta on the host, and scores the
configurations with eq. (11). It returns a :class:`SweepResult`; writing it is
:mod:`jaxcath.rundir`'s job.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .anatomy import load_anatomy
from .aorta import Aorta, arc_length
from .catheter_mesh import MeshBatch, pack_meshes, pose_mesh
from .objective import pairwise_sq
from .config import SweepConfig
from .design import DesignBatch, enumerate_configurations, pack_designs
from .errors import JaxcathError
from .estimate import check_budget, estimate_study
from .fit import (INFEASIBLE, NON_FINITE, FitOptions, LaneSolver, centerline_offsets, make_sweep_data,
                  window_size)
from .initial import START_KINDS, geometric_starts, neighbour_starts, positions
from .kinematics import chain_points
from .penetration import AortaScene, check_watertight
from .score import failed_problems, score_configurations


@dataclass
class SweepResult:
    """Everything a sweep computed (numpy arrays, host side).

    Per problem (N = all configuration x position pairs, configuration-major):
    ``c`` (N,) configuration index, ``j`` (N,) aorta position index, ``q`` (N, 4),
    ``w`` (N, K, 2) 1/mm, ``objective`` (N,) eq. (4) point-to-point mm^2, ``objective_solver``
    (N,) the solver's eq. (4), ``constraint`` (N,), ``status`` (N,), ``start_kind`` (N,),
    ``points`` (N, P, 3) mm, ``penetration`` (N,) mm^2, ``n_outside`` (N,).
    Per configuration: ``scores`` (a dict of (C,) arrays, see :func:`score_configurations`).
    """

    cfg: SweepConfig
    batch: DesignBatch
    meshes: MeshBatch
    aorta: Aorta
    c: np.ndarray
    j: np.ndarray
    q: np.ndarray
    w: np.ndarray
    objective: np.ndarray
    objective_solver: np.ndarray
    constraint: np.ndarray
    status: np.ndarray
    start_kind: np.ndarray
    points: np.ndarray
    penetration: np.ndarray
    n_outside: np.ndarray
    scores: dict
    lane_status: np.ndarray
    timings_s: dict = field(default_factory=dict)
    n_lanes: int = 0

    @property
    def n_problems(self) -> int:
        return len(self.c)


def load_aorta(cfg: SweepConfig) -> Aorta:
    """The anatomy named by ``cfg.aorta`` (see :func:`~jaxcath.anatomy.load_anatomy`)."""
    return load_anatomy(cfg.aorta)


def geometric_kinds(cfg: SweepConfig) -> np.ndarray:
    """Indices into :data:`~jaxcath.initial.START_KINDS` of the configured geometric starts."""
    return np.array([START_KINDS.index(k.strip()) for k in cfg.fit.starts.split(",") if k.strip()])


def fit_options(cfg: SweepConfig) -> FitOptions:
    f = cfg.fit
    return FitOptions(iterations=f.iterations, outer_iterations=f.outer_iterations,
                      segment=f.distance == "segment", polish_iterations=f.polish_iterations, rho=f.rho, damping=f.damping, ftol=f.ftol,
                      constraint_tol=f.constraint_tol)


def _usable(objective: np.ndarray, status: np.ndarray) -> np.ndarray:
    """Lanes whose result may be kept: finite and feasible."""
    return (status != NON_FINITE) & (status != INFEASIBLE) & np.isfinite(objective)


def _select_best(objective, status, n_start):
    """Index of the best start per problem: lowest objective among finite, feasible lanes."""
    obj = objective.reshape(-1, n_start)
    ok = _usable(obj, status.reshape(-1, n_start))
    key = np.where(ok, obj, np.inf)
    fallback = np.where(np.isfinite(obj), obj, np.inf) + 1e30
    return np.argmin(np.where(ok.any(axis=1, keepdims=True), key, fallback), axis=1)


def _take(lanes: dict, idx: np.ndarray, n_start: int) -> dict:
    rows = np.arange(len(idx)) * n_start + idx
    return {k: v[rows] for k, v in lanes.items()}


def _merge(best: dict, cand: dict, cand_kind: np.ndarray) -> None:
    """Replace best-so-far problems where the candidate is better (in place)."""
    def key(d):
        return np.where(_usable(d["objective"], d["status"]), d["objective"], np.inf)

    better = key(cand) < key(best)
    for k in best:
        if k == "start_kind":
            continue
        best[k] = np.where(better.reshape((-1,) + (1,) * (best[k].ndim - 1)), cand[k], best[k])
    best["start_kind"] = np.where(better, cand_kind, best["start_kind"])


@jax.jit
def _centerlines(q, origin, w, part_length, part_actuator, sample_part, sample_s):
    return jax.vmap(chain_points)(q, origin, w, part_length, part_actuator, sample_part, sample_s)


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="lane", leave=False, mininterval=0.5)


def run_sweep(cfg: SweepConfig, aorta: Aorta | None = None) -> SweepResult:
    """Run the whole design study of ``cfg`` on one anatomy.

    Parameters
    ----------
    cfg : SweepConfig
    aorta : Aorta, optional
        Anatomy to use instead of the one ``cfg.aorta`` names.
    """
    t0 = time.perf_counter()
    aorta = aorta if aorta is not None else load_aorta(cfg)
    return run_study(cfg, [aorta], t_aorta=time.perf_counter() - t0)[0]


def run_study(cfg: SweepConfig, aortas: list[Aorta], t_aorta: float = 0.0) -> list[SweepResult]:
    """Run the design study of ``cfg`` on several anatomies in one batched solve (a cohort).

    Every (patient, configuration, position) problem goes into the same lanes of one compiled
    program; the centre lines are stacked, each padded so no window crosses into the next.

    Returns
    -------
    list of SweepResult, one per anatomy, in order. ``timings_s`` of each holds the shared
    stages (compile, fit) and its own (penetration, score).
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {"aorta": t_aorta}
    check_budget(cfg, estimate_study(cfg, [a.centerline for a in aortas]))  # before enumerating anything
    K = cfg.design.max_actuators
    configs = enumerate_configurations(cfg.components, cfg.design)
    batch = pack_designs(configs, cfg.design, n_parts=3 * K + 3, n_actuators=K)
    cls = [a.centerline for a in aortas]
    p_of, c, j = [], [], []
    for p, (a, cl) in enumerate(zip(aortas, cls)):
        check_watertight(a.vertices, a.faces, a.name)
        pos = positions(cl, batch.length)
        if sum(len(x) for x in pos) == 0:
            raise JaxcathError(f"aorta '{a.name}': its centre line ({arc_length(cl)[-1]:.0f} mm) is shorter "
                               f"than every catheter ({batch.length.min():.0f} mm or more)")
        c.append(np.concatenate([np.full(len(x), i, np.int32) for i, x in enumerate(pos)]))
        j.append(np.concatenate(pos).astype(np.int32))
        p_of.append(np.full(len(c[-1]), p, np.int32))
    p_of, c, j = np.concatenate(p_of), np.concatenate(c), np.concatenate(j)
    N = len(c)

    dtype = jnp.float64 if cfg.fit.dtype == "float64" else jnp.float32
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    T = window_size(batch.length.max(), cls)
    data = make_sweep_data(batch, cls, T, dtype)
    jg = (centerline_offsets(cls, T)[p_of] + j).astype(np.int32)  # index into the stacked centre lines
    stacked = np.asarray(data.aorta, np.float64)
    solver = LaneSolver(data, fit_options(cfg), T, cfg.fit.chunk_size, K, workers=cfg.fit.workers or None)
    timings["compile"] = solver.compile()

    t0 = time.perf_counter()
    kinds = geometric_kinds(cfg)
    starts = [geometric_starts(cl, batch, c[p_of == p], j[p_of == p]) for p, cl in enumerate(cls)]
    q0 = np.concatenate([s[0] for s in starts])[:, kinds]  # problems are grouped by patient, in order
    w0 = np.concatenate([s[1] for s in starts])[:, kinds]
    S = len(kinds)
    n_lanes = N * S + N * 2 * cfg.fit.neighbour_passes
    bar = _progress(n_lanes, "fit", cfg.output.progress)
    lanes = solver.solve(np.repeat(c, S), np.repeat(jg, S), q0.reshape(N * S, 4), w0.reshape(N * S, K, 2), bar)
    lane_status = [lanes["status"]]
    idx = _select_best(lanes["objective"], lanes["status"], S)
    best = _take(lanes, idx, S)
    best["start_kind"] = kinds[idx].astype(np.int32)
    for _ in range(cfg.fit.neighbour_passes):
        qn, wn = neighbour_starts(c, jg, best["q"], best["w"])
        lanes = solver.solve(np.repeat(c, 2), np.repeat(jg, 2), qn.reshape(N * 2, 4), wn.reshape(N * 2, K, 2), bar,
                             iterations=cfg.fit.neighbour_iterations, rounds=cfg.fit.neighbour_rounds)
        lane_status.append(lanes["status"])
        idx = _select_best(lanes["objective"], lanes["status"], 2)
        _merge(best, _take(lanes, idx, 2), 3 + idx.astype(np.int32))
    if bar is not None:
        bar.close()
    timings["fit"] = time.perf_counter() - t0
    lane_status = np.concatenate(lane_status)
    lane_patient = np.concatenate([np.repeat(p_of, S)] + [np.repeat(p_of, 2)] * cfg.fit.neighbour_passes)

    t0 = time.perf_counter()
    points = np.asarray(_centerlines(
        jnp.asarray(best["q"], dtype), jnp.asarray(stacked[jg], dtype), jnp.asarray(best["w"], dtype),
        data.part_length[c], data.part_actuator[c], data.sample_part[c], data.sample_s[c]), np.float64)
    points[~batch.sample_mask[c]] = np.nan
    timings["centerlines"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    meshes = pack_meshes(configs, cfg.design.mesh_resolution_mm)
    timings["meshes"] = time.perf_counter() - t0
    shared = time.perf_counter() - t_start

    results = []
    for p, (a, cl) in enumerate(zip(aortas, cls)):
        t_p = time.perf_counter()
        m = p_of == p
        bp = {k: v[m] for k, v in best.items()}
        t0 = time.perf_counter()
        scene = AortaScene(a.vertices, a.faces)
        pen, n_out = _penetration(cfg, scene, meshes, batch, c[m], cl[j[m]], bp, dtype, cl)
        tp = dict(timings, penetration=time.perf_counter() - t0)
        t0 = time.perf_counter()
        failed = failed_problems(bp["status"], bp["objective_point"], pen)
        scores = score_configurations(batch, c[m], pen, bp["w"], cfg.score.alpha, cfg.score.beta, failed)
        tp["score"] = time.perf_counter() - t0
        tp["total"] = shared + t_aorta + (time.perf_counter() - t_p)
        n_lanes_p = int((lane_patient == p).sum())
        results.append(SweepResult(cfg, batch, meshes, a, c[m], j[m], bp["q"], bp["w"], bp["objective_point"],
                                   bp["objective"], bp["constraint"], bp["status"], bp["start_kind"],
                                   points[m], pen, n_out, scores, lane_status[lane_patient == p], tp, n_lanes_p))
    return results


@jax.jit
def _pose_and_screen(q, origin, w, part_length, part_actuator, ring_part, ring_s, ring, radial, ring_radius,
                     centerline, r_in):
    """Posed meshes (B, V, 3) and, per vertex, whether it is certainly inside the aorta: its
    ring lies within a ball around a centre-line point that is free of the wall (radius r_in)."""

    def one(q, o, w, pl, pa, rp, rs, rg, rad, rr):
        verts, centres = pose_mesh(q, o, w, pl, pa, rp, rs, rg, rad)
        d = jnp.sqrt(pairwise_sq(centres, centerline))
        sure = jnp.any(d + rr[:, None] < r_in[None, :] - 1e-3, axis=1)
        return verts, sure[rg]

    return jax.vmap(one)(q, origin, w, part_length, part_actuator, ring_part, ring_s, ring, radial, ring_radius)


def _penetration(cfg, scene: AortaScene, meshes: MeshBatch, batch: DesignBatch, c, origin, best, dtype,
                 centerline):
    """Eq. (10) per problem: pose meshes in JAX in fixed-size chunks, test them on the host.

    Vertices that a conservative screen proves inside skip the ray casting; the result is the
    same as testing every vertex (checked in the tests)."""
    N = len(c)
    V = meshes.part.shape[1]
    B = max(1, min(N, cfg.penetration.chunk_vertices // V))
    pen = np.zeros(N)
    n_out = np.zeros(N, np.int64)
    arr = lambda a, t=dtype: jnp.asarray(a, t)
    cl = arr(centerline)
    r_in = arr(scene.inscribed_radius(centerline))
    for start in range(0, N, B):
        idx = np.arange(start, min(start + B, N))
        padded = np.concatenate([idx, np.full(B - len(idx), idx[0])])
        cc = c[padded]
        verts, sure = _pose_and_screen(
            arr(best["q"][padded]), arr(origin[padded]), arr(best["w"][padded]),
            arr(batch.part_length[cc]), arr(batch.part_actuator[cc], jnp.int32),
            arr(meshes.ring_part[cc], jnp.int32), arr(meshes.ring_s[cc]), arr(meshes.ring[cc], jnp.int32),
            arr(meshes.radial[cc]), arr(meshes.ring_radius[cc]), cl, r_in)
        n = len(idx)
        p, k = scene.penetration(np.asarray(verts)[:n], meshes.mask[c[idx]], np.asarray(sure)[:n])
        pen[idx], n_out[idx] = p, k
    return pen, n_out
