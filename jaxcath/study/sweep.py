"""The design study end to end: :func:`run_study` chains the stages of :mod:`.stages`.

:func:`run_sweep` runs one anatomy, :func:`run_study` several in one batched solve (a
cohort): every (patient, configuration, position, start) lane goes into the same compiled
program. The result is a :class:`SweepResult` per anatomy; writing it is
:mod:`jaxcath.output.rundir`'s job.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..anatomy.aorta import Aorta
from ..anatomy.load import load_anatomy
from ..catheter.design import DesignBatch
from ..catheter.mesh import MeshBatch, pack_meshes
from ..config import SweepConfig
from .estimate import check_budget, estimate_study
from .score import Scores
from .stages import (
    build_problems,
    design_space_pads,
    fix_roll,
    make_solver,
    neighbour_pass,
    penetrate_patient,
    pose_centerlines,
    score_patient,
    solve_starts,
)

__all__ = ["SweepResult", "load_aorta", "run_sweep", "run_study"]


@dataclass
class SweepResult:
    """Everything a sweep computed on one anatomy (numpy arrays, host side).

    Per problem (N = all configuration x position pairs, configuration-major): ``c`` (N,)
    configuration index, ``j`` (N,) aorta position index, ``q`` (N, 4), ``w`` (N, K, 2) 1/mm,
    ``objective`` (N,) eq. (4) point-to-point as written, mm^2, ``solver_objective`` (N,) what
    the solver minimised and ranked its starts by, mm^2, ``constraint`` (N,), ``status`` (N,),
    ``start_kind`` (N,), ``points`` (N, P, 3) mm, ``penetration`` (N,) mm^2, ``n_outside`` (N,).
    Per configuration: ``scores``. Per lane: ``lane_status``.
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
    solver_objective: np.ndarray
    constraint: np.ndarray
    status: np.ndarray
    start_kind: np.ndarray
    points: np.ndarray
    penetration: np.ndarray
    n_outside: np.ndarray
    scores: Scores
    lane_status: np.ndarray
    timings_s: dict = field(default_factory=dict)
    n_lanes: int = 0

    @property
    def n_problems(self) -> int:
        return len(self.c)


def load_aorta(cfg: SweepConfig) -> Aorta:
    """The anatomy named by ``cfg.aorta`` (see :func:`~jaxcath.anatomy.load.load_anatomy`)."""
    return load_anatomy(cfg.aorta)


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="lane", leave=False, mininterval=0.5)


def run_sweep(cfg: SweepConfig, aorta: Aorta | None = None, log=None) -> SweepResult:
    """Run the whole design study of ``cfg`` on one anatomy.

    Parameters
    ----------
    cfg : SweepConfig
    aorta : Aorta, optional
        Anatomy to use instead of the one ``cfg.aorta`` names.
    log : callable, optional
        Gets the study's estimated size as one line (the CLI passes ``print``).
    """
    t0 = time.perf_counter()
    aorta = aorta if aorta is not None else load_aorta(cfg)
    return run_study(cfg, [aorta], t_aorta=time.perf_counter() - t0, log=log)[0]


def run_study(cfg: SweepConfig, aortas: list[Aorta], t_aorta: float = 0.0, log=None) -> list[SweepResult]:
    """Run the design study of ``cfg`` on several anatomies in one batched solve (a cohort).

    Every (patient, configuration, position) problem goes into the same lanes of one compiled
    program; the centre lines are stacked, each padded so no window crosses into the next.
    Before anything is enumerated or compiled, the study's size is estimated, passed to
    ``log`` as one line, and a study past ``limits.memory_gib`` is refused.

    Returns
    -------
    list of SweepResult, one per anatomy, in order. ``timings_s`` of each holds the shared
    stages (compile, fit) and its own (penetration, score).
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {"aorta": t_aorta}
    size = estimate_study(cfg, [a.centerline for a in aortas])  # before enumerating anything
    if log is not None:
        log(f"size: {size.describe()}")
    check_budget(cfg, size)
    problems = build_problems(cfg, aortas)
    solver = make_solver(cfg, problems)
    timings["compile"] = solver.compile()

    t0 = time.perf_counter()
    n_lanes = problems.n * (len(cfg.fit.start_kinds) + 2 * cfg.fit.neighbour_passes)
    bar = _progress(n_lanes, "fit", cfg.output.progress)
    try:
        fits = solve_starts(cfg, problems, solver, bar)
        for _ in range(cfg.fit.neighbour_passes):
            fits = neighbour_pass(cfg, problems, solver, fits, bar)
    finally:
        if bar is not None:
            bar.close()
    fits = fits._replace(best=fix_roll(problems, fits.best))
    timings["fit"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    points = pose_centerlines(problems, fits.best)
    timings["centerlines"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pads = design_space_pads(cfg)  # the design space's mesh sizes: one posing program for any subset
    meshes = pack_meshes(problems.configs, cfg.design.mesh_resolution_mm, n_vertices=pads["V"], n_rings=pads["R"])
    timings["meshes"] = time.perf_counter() - t0
    shared = time.perf_counter() - t_start

    results = []
    for p, a in enumerate(aortas):
        t_p = time.perf_counter()
        m = problems.patient == p
        best = type(fits.best)(*(x[m] for x in fits.best))
        pen, n_out = penetrate_patient(cfg, problems, meshes, a, p, best)
        tp = dict(timings, penetration=time.perf_counter() - t_p)
        t0 = time.perf_counter()
        scores = score_patient(cfg, problems, p, best, pen)
        tp["score"] = time.perf_counter() - t0
        tp["total"] = shared + t_aorta + (time.perf_counter() - t_p)
        lanes_p = fits.lane_patient == p
        if problems.short[p]:
            a = replace(a, notes=a.notes + (problems.short[p],))
        results.append(SweepResult(
            cfg=cfg, batch=problems.batch, meshes=meshes, aorta=a, c=problems.c[m], j=problems.j[m], q=best.q,
            w=best.w, objective=best.objective, solver_objective=best.solver_objective, constraint=best.constraint,
            status=best.status, start_kind=fits.start_kind[m], points=points[m], penetration=pen, n_outside=n_out,
            scores=scores, lane_status=fits.lane_status[lanes_p], timings_s=tp, n_lanes=int(lanes_p.sum())))
    return results
