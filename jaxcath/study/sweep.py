"""The design study end to end, chaining the stages of :mod:`.stages`.

:func:`run_sweep` runs one anatomy block by block (:mod:`.blocks`): each block of
configurations is solved and, when a result store is given, written to it at once, so memory
does not grow with the sweep and a killed sweep resumes from its last finished block.
:func:`run_study` solves several anatomies in one batched solve, in memory (``jaxcath
optimize`` uses it). The result is a :class:`SweepResult` per anatomy; writing it is
:mod:`jaxcath.output.rundir`'s job.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from ..anatomy.aorta import Aorta
from ..anatomy.load import load_anatomy
from ..catheter.design import DesignBatch
from ..catheter.mesh import MeshBatch, pack_meshes
from ..config import SweepConfig
from ..errors import JaxcathError
from ..fit.runner import LaneSolver
from ..fit.solution import STATUS_NAMES
from .blocks import (
    block_ranges,
    catheter_points,
    concat_blocks,
    from_grids,
    positions_padded,
    solve_block,
    to_grids,
)
from .estimate import check_budget, estimate_study
from .score import Scores, failed_problems, score_configurations
from .stages import (
    Problems,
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

__all__ = [
    "SweepResult",
    "SweepPlan",
    "load_aorta",
    "plan_sweep",
    "solve_stored_block",
    "run_sweep",
    "run_study",
    "result_from_blocks",
]


@dataclass
class SweepResult:
    """Everything a sweep computed on one anatomy (numpy arrays, host side).

    Per problem (N = all configuration x position pairs, configuration-major): ``c`` (N,)
    configuration index, ``j`` (N,) aorta position index, ``q`` (N, 4), ``w`` (N, K, 2) 1/mm,
    ``objective`` (N,) eq. (4) point-to-point as written, mm^2, ``solver_objective`` (N,) what
    the solver minimised and ranked its starts by, mm^2, ``constraint`` (N,), ``status`` (N,),
    ``start_kind`` (N,), ``penetration`` (N,) mm^2, ``n_outside`` (N,) catheter vertices outside
    the wall, ``n_past_end`` (N,) vertices past a vessel end (not penetration). Per configuration:
    ``scores``. Per lane: ``lane_status``. ``points`` (N, P, 3) mm, the catheters' centre lines,
    only where a stage kept them; :meth:`catheter_points` recomputes them otherwise.
    ``blocks`` and ``resumed_blocks``: how many blocks the sweep had, and how many a resumed
    run read back from its store instead of solving; ``recomputed_blocks``: the finished blocks
    (indices) a resumed run solved again because their chunk files failed their checksums.
    """

    cfg: SweepConfig
    batch: DesignBatch
    meshes: MeshBatch | None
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
    penetration: np.ndarray
    n_outside: np.ndarray
    n_past_end: np.ndarray
    scores: Scores
    lane_status: np.ndarray
    timings_s: dict = field(default_factory=dict)
    n_lanes: int = 0
    points: np.ndarray | None = None
    blocks: int = 1
    resumed_blocks: int = 0
    recomputed_blocks: tuple = ()

    @property
    def n_problems(self) -> int:
        return len(self.c)

    def mesh_batch(self, rows=None) -> MeshBatch:
        """The configurations' mesh templates (padded to the design space's sizes), packed on
        first use when the sweep did not keep them; ``rows`` (sorted configuration indices):
        only those configurations' templates, in that order (not kept)."""
        if rows is not None or self.meshes is None:
            pads = design_space_pads(self.cfg)
            configs = list(self.batch.configurations)
            meshes = pack_meshes(
                configs if rows is None else [configs[i] for i in rows],
                self.cfg.design.mesh_resolution_mm,
                n_vertices=pads["V"],
                n_rings=pads["R"],
            )
            if rows is not None:
                return meshes
            self.meshes = meshes
        return self.meshes

    def catheter_points(self, idx=None) -> np.ndarray:
        """(n, P, 3) float64 mm: the catheter centre lines of problems ``idx`` (default all),
        NaN padding; recomputed from the solutions unless the sweep kept them."""
        idx = np.arange(self.n_problems) if idx is None else np.asarray(idx, np.int64)
        if self.points is not None:
            return self.points[idx]
        dtype = self.cfg.fit.array_dtype
        return catheter_points(
            self.batch, self.aorta.centerline, self.c[idx], self.j[idx], self.q[idx], self.w[idx], dtype
        )


def load_aorta(cfg: SweepConfig) -> Aorta:
    """The anatomy named by ``cfg.aorta`` (see :func:`~jaxcath.anatomy.load.load_anatomy`)."""
    with stage_progress("loading the anatomy (units, repair, centre line)", cfg.output.progress):
        return load_anatomy(cfg.aorta)


@contextlib.contextmanager
def stage_progress(desc: str, enabled: bool):
    """A one-step ``tqdm.auto`` bar for a long stage without steps of its own (it shows that
    something runs, and for how long), or nothing when ``enabled`` is false."""
    bar = _progress(1, desc, enabled, unit="stage")
    try:
        yield
    finally:
        if bar is not None:
            bar.update(1)
            bar.close()


def _progress(total: int, desc: str, enabled: bool, unit: str = "lane"):
    """A ``tqdm.auto`` bar (a widget in a notebook, text in a terminal), or None: also when
    stderr is not a terminal (a log file, CI, a pipe), where a bar's carriage returns are noise
    and would break the one-line error a failing stage prints."""
    import sys

    interactive = "ipykernel" in sys.modules or (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    if not enabled or not interactive:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, mininterval=0.5)


class SweepPlan(NamedTuple):
    """What every block of one anatomy's sweep shares, in the process that solves them:
    ``problems`` (:class:`~.stages.Problems`), ``solver`` (its chunk program, compiled on first
    use), ``pads`` (the design space's mesh sizes: one posing program for any subset), ``J``
    (positions per configuration, padded) and ``ranges`` (each block's configuration rows)."""

    problems: Problems
    solver: LaneSolver
    pads: dict
    J: int
    ranges: list


def plan_sweep(cfg: SweepConfig, aorta: Aorta, allow_short: bool = False) -> SweepPlan:
    """Stages 1-2 of one anatomy's sweep: its problems, its solver and its blocks. The same
    in every process given the same ``cfg`` and ``aorta``, so any process can solve any block."""
    problems = build_problems(cfg, [aorta], allow_short=allow_short)
    C = len(problems.configs)
    return SweepPlan(
        problems,
        make_solver(cfg, problems),
        design_space_pads(cfg),
        positions_padded(problems.c, C),
        block_ranges(C, cfg.output.block_configs),
    )


def solve_stored_block(
    cfg: SweepConfig, plan: SweepPlan, scene, aorta: Aorta, k: int, sink=None, progress=None
) -> tuple[dict, dict]:
    """Block ``k`` of ``plan`` solved (:func:`~.blocks.solve_block`, eq. (10) against ``scene``)
    and, given a store ``sink``, written into it. Returns its grids and its record."""
    rows = plan.ranges[k]
    blk, record = solve_block(cfg, plan.problems, plan.solver, scene, rows, plan.pads, progress)
    grids = to_grids(blk, plan.problems.batch, aorta.centerline, rows, plan.J)
    if sink is not None:
        record = sink.write_block(k, grids, record)  # with its chunks' checksums
    return grids, record


def run_sweep(
    cfg: SweepConfig, aorta: Aorta | None = None, log=None, store=None, allow_short: bool = False, remote=None
) -> SweepResult:
    """Run the whole design study of ``cfg`` on one anatomy, block by block.

    Parameters
    ----------
    cfg : SweepConfig
    aorta : Aorta, optional
        Anatomy to use instead of the one ``cfg.aorta`` names.
    log : callable, optional
        Gets the study's estimated size as one line (the CLI passes ``print``).
    store : callable, optional
        ``store(aorta, names, J, K, block_configs)`` returns where each block's results go (a
        :class:`~jaxcath.output.store.ResultStore`: ``done(k)``, ``read_block(k)``,
        ``write_block(k, grids, record)``). A block the store already holds is read back, not
        solved. Without one, the results stay in memory.
    allow_short : bool
        A centre line shorter than every catheter gives a result with no problems (nothing
        ranked, a note) instead of one error line: a cohort goes on without that patient.
    remote : callable, optional
        ``remote(todo, progress)`` has the blocks ``todo`` (indices) solved elsewhere and written
        into the store, and returns their records ``{k: record}`` when all are
        (:func:`jaxcath.output.cluster.block_runner`: Dask tasks); they are then read back. Needs ``store``. This
        process then neither compiles the solver nor builds the ray-casting scene.
    """
    t_start = time.perf_counter()
    aorta = aorta if aorta is not None else load_aorta(cfg)
    t_aorta = time.perf_counter() - t_start
    size = estimate_study(cfg, [aorta.centerline])  # before enumerating anything
    if log is not None:
        log(f"size: {size.describe()}")
    check_budget(cfg, size)
    if remote is not None and store is None:
        raise ValueError("run_sweep: remote blocks need a store to be written into")
    t0 = time.perf_counter()
    plan = plan_sweep(cfg, aorta, allow_short)
    problems = plan.problems
    if problems.short[0]:
        aorta = replace(aorta, notes=aorta.notes + (problems.short[0],))
    timings: dict[str, float] = {"aorta": t_aorta, "problems": time.perf_counter() - t0, "compile": 0.0}
    if remote is None:
        with stage_progress("compiling the solver (cached after the first run)", cfg.output.progress):
            timings["compile"] = plan.solver.compile()
    batch, K, ranges = problems.batch, cfg.design.max_actuators, plan.ranges
    sink = store(aorta, list(batch.names), plan.J, K, cfg.output.block_configs) if store is not None else None
    # a finished block is trusted only if its chunk files are those its marker recorded
    damaged = sink.verify_finished() if sink is not None and problems.n else {}
    if damaged and log is not None:
        log(_damaged_note(damaged, len(ranges)))
    scene = aorta.scene() if remote is None else None
    n_lanes = problems.n * (len(cfg.fit.start_kinds) + 2 * cfg.fit.neighbour_passes)
    bar = _progress(n_lanes, "fit", cfg.output.progress)
    parts, records, resumed = [], [], 0
    for name in ("fit", "meshes", "penetration"):
        timings[name] = 0.0
    try:
        elsewhere: dict[int, dict] = {}  # blocks solved just now by other processes: their records
        if remote is not None and problems.n:
            todo = [k for k in range(len(ranges)) if sink.done(k) is None]
            elsewhere = remote(todo, bar) if todo else {}
            if set(todo) - set(elsewhere):
                raise RuntimeError(
                    f"run_sweep: the remote runner returned no record of blocks {sorted(set(todo) - set(elsewhere))}"
                )
        for k, rows in enumerate(ranges):
            if problems.n == 0:  # a short patient: nothing to solve, nothing to store
                grids, record = to_grids(concat_blocks([], K), batch, aorta.centerline, rows, plan.J), {"lanes": 0}
            elif k in elsewhere:  # read back; its marker may not be visible here yet, the task's record is
                if why := sink.verify(k, elsewhere[k]):
                    raise JaxcathError(
                        f"block {k}, as a Dask worker wrote it, fails its checksums ({why}); run the "
                        "same command again: it solves that block again"
                    )
                grids, record = sink.read_block(k), elsewhere[k]
                for name, v in record["timings_s"].items():
                    timings[name] += v
            elif (record := sink.done(k) if sink is not None else None) is not None:  # finished before
                grids, resumed = sink.read_block(k), resumed + 1
                if bar is not None:
                    bar.update(record["lanes"])
            else:
                if bar is not None:
                    bar.set_description(f"block {k + 1}/{len(ranges)}: fit, then eq. (10)")
                grids, record = solve_stored_block(cfg, plan, scene, aorta, k, sink, bar)
                for name, v in record["timings_s"].items():
                    timings[name] += v
            parts.append(from_grids(grids, rows))  # the stored values, also without a store: one path
            records.append(record)
    finally:
        if bar is not None:
            bar.close()
    t0 = time.perf_counter()
    counts = {k: sum(r.get("lane_status_counts", {}).get(str(k), 0) for r in records) for k in STATUS_NAMES}
    result = result_from_blocks(
        cfg,
        batch,
        aorta,
        concat_blocks(parts, K),
        counts,
        timings_s=timings,
        n_lanes=int(sum(r["lanes"] for r in records)),
        blocks=len(ranges),
        resumed_blocks=resumed,
        recomputed_blocks=tuple(sorted(damaged)),
    )
    timings["score"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return result


def _damaged_note(damaged: dict[int, str], n_blocks: int) -> str:
    """One line naming the finished blocks whose chunk files failed their checksums."""
    ks = sorted(damaged)
    which = ", ".join(str(k) for k in ks[:10]) + (", ..." if len(ks) > 10 else "")
    return (
        f"resume: {len(ks)} of {n_blocks} finished blocks fail their checksums and are solved again, not read "
        f"back: block{'s' if len(ks) > 1 else ''} {which} (block {ks[0]}: {damaged[ks[0]]})"
    )


def result_from_blocks(
    cfg: SweepConfig, batch: DesignBatch, aorta: Aorta, flat, lane_counts: dict, **extra
) -> SweepResult:
    """A :class:`SweepResult` of flat per-problem results (a :class:`~.blocks.BlockResult`,
    configuration-major), scored by eq. (11) with the failed fits unranked; ``lane_counts``
    maps each status code to its number of lanes. A sweep and a run folder read back
    (:func:`~jaxcath.output.load.load_run`) go through here, so their scores are the same bits."""
    failed = failed_problems(flat.status, flat.objective, flat.penetration)
    scores = score_configurations(batch, flat.c, flat.penetration, flat.w, cfg.score.alpha, cfg.score.beta, failed)
    lane_status = np.repeat(np.array(list(lane_counts), np.int32), list(lane_counts.values()))
    return SweepResult(
        cfg=cfg,
        batch=batch,
        meshes=None,
        aorta=aorta,
        c=flat.c,
        j=flat.j,
        q=flat.q,
        w=flat.w,
        objective=flat.objective,
        solver_objective=flat.solver_objective,
        constraint=flat.constraint,
        status=flat.status,
        start_kind=flat.start_kind,
        penetration=flat.penetration,
        n_outside=flat.n_outside,
        n_past_end=flat.n_past_end,
        scores=scores,
        lane_status=lane_status,
        **extra,
    )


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
        pen, n_out, n_past = penetrate_patient(cfg, problems, meshes, a, p, best)
        tp = dict(timings, penetration=time.perf_counter() - t_p)
        t0 = time.perf_counter()
        scores = score_patient(cfg, problems, p, best, pen)
        tp["score"] = time.perf_counter() - t0
        tp["total"] = shared + t_aorta + (time.perf_counter() - t_p)
        lanes_p = fits.lane_patient == p
        if problems.short[p]:
            a = replace(a, notes=a.notes + (problems.short[p],))
        results.append(
            SweepResult(
                cfg=cfg,
                batch=problems.batch,
                meshes=meshes,
                aorta=a,
                c=problems.c[m],
                j=problems.j[m],
                q=best.q,
                w=best.w,
                objective=best.objective,
                solver_objective=best.solver_objective,
                constraint=best.constraint,
                status=best.status,
                start_kind=fits.start_kind[m],
                penetration=pen,
                n_outside=n_out,
                n_past_end=n_past,
                scores=scores,
                lane_status=fits.lane_status[lanes_p],
                timings_s=tp,
                n_lanes=int(lanes_p.sum()),
                points=points[m],
            )
        )
    return results
