"""The design study end to end, chaining the stages of :mod:`.stages`.

:func:`run_sweep` runs one anatomy block by block (:mod:`.blocks`): each block of
configurations is solved and, when a result store is given, written to it at once, so memory
does not grow with the sweep and a killed sweep resumes from its last finished block.
:func:`run_study` solves several anatomies in one batched solve, in memory (``jaxcath
optimize`` runs :func:`run_sweep` per patient instead, as ``jaxcath sweep`` would). The result
is a :class:`SweepResult` per anatomy; writing it is :mod:`jaxcath.output.rundir`'s job.
"""

from __future__ import annotations

import contextlib
import functools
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
from ..fit.solution import STATUS_NAMES, Solutions, StatusCauses
from ..runtime import timed
from .blocks import BlockRecord, block_ranges, catheter_points, positions_padded, solve_block
from .estimate import check_budget, estimate_study
from .fitting import fit_problems
from .score import Scores, failed_problems, score_configurations
from .stages import (
    Problems,
    SpacePads,
    build_problems,
    design_space_pads,
    fix_roll,
    make_solver,
    penetrate_patient,
    pose_centerlines,
    score_patient,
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
    "stage_progress",
    "progress_bar",
]


@dataclass(frozen=True)
class SweepResult:
    """Everything a sweep computed on one anatomy (numpy arrays, host side); frozen: a changed
    copy is ``dataclasses.replace(result, ...)``.

    ``solutions``: every problem's :class:`~jaxcath.fit.solution.Solutions` (N = all
    configuration x position pairs, configuration-major); its fields read through as
    read-only properties, so ``result.c`` is ``result.solutions.c``. Per configuration: ``scores``. Per lane:
    ``lane_status``. ``points`` (N, P, 3) mm, the catheters' centre lines, only where a stage
    kept them; :meth:`catheter_points` recomputes them otherwise. ``blocks`` and
    ``resumed_blocks``: how many blocks the sweep had, and how many a resumed run read back
    from its store instead of solving; ``recomputed_blocks``: the finished blocks (indices) a
    resumed run solved again because their chunk files failed their checksums.
    """

    cfg: SweepConfig
    batch: DesignBatch
    meshes: MeshBatch | None
    aorta: Aorta
    solutions: Solutions
    scores: Scores
    lane_status: np.ndarray
    timings_s: dict = field(default_factory=dict)
    n_lanes: int = 0
    points: np.ndarray | None = None
    blocks: int = 1
    resumed_blocks: int = 0
    recomputed_blocks: tuple = ()

    # the per-problem fields of ``solutions``, read-only: ``result.c`` is ``result.solutions.c``
    @property
    def c(self) -> np.ndarray:
        """``solutions.c``: (N,) int, each problem's configuration."""
        return self.solutions.c

    @property
    def j(self) -> np.ndarray:
        """``solutions.j``: (N,) int, each problem's position (index into the centre line)."""
        return self.solutions.j

    @property
    def q(self) -> np.ndarray:
        """``solutions.q``: (N, 4), each kept solution's proximal-frame unit quaternion z (scalar first)."""
        return self.solutions.q

    @property
    def w(self) -> np.ndarray:
        """``solutions.w``: (N, K, 2) 1/mm, each actuator's bending vector kappa (cos eta, sin eta)."""
        return self.solutions.w

    @property
    def objective(self) -> np.ndarray:
        """``solutions.objective``: (N,) mm^2, eq. (4) point-to-point as written."""
        return self.solutions.objective

    @property
    def solver_objective(self) -> np.ndarray:
        """``solutions.solver_objective``: (N,) mm^2, what the solver minimised and ranked its starts by."""
        return self.solutions.solver_objective

    @property
    def constraint(self) -> np.ndarray:
        """``solutions.constraint``: (N,), the constraint T(z)u0 . dq_j / abs(dq_j)."""
        return self.solutions.constraint

    @property
    def status(self) -> np.ndarray:
        """``solutions.status``: (N,) :class:`~jaxcath.fit.solution.Status`."""
        return self.solutions.status

    @property
    def start_kind(self) -> np.ndarray:
        """``solutions.start_kind``: (N,) index into :data:`~jaxcath.fit.initial.START_KINDS`."""
        return self.solutions.start_kind

    @property
    def penetration(self) -> np.ndarray:
        """``solutions.penetration``: (N,) mm^2, eq. (10)."""
        return self.solutions.penetration

    @property
    def n_outside(self) -> np.ndarray:
        """``solutions.n_outside``: (N,) catheter vertices outside the wall."""
        return self.solutions.n_outside

    @property
    def n_past_end(self) -> np.ndarray:
        """``solutions.n_past_end``: (N,) catheter vertices past a vessel end (not penetration)."""
        return self.solutions.n_past_end

    @property
    def multiplier(self) -> np.ndarray:
        """``solutions.multiplier``: (N,) eq. (6)'s multiplier at each solution."""
        return self.solutions.multiplier

    @property
    def n_problems(self) -> int:
        return len(self.solutions.c)

    def status_causes(self) -> StatusCauses:
        """Which problems ended on a curvature bound or at eq. (6) (:class:`~jaxcath.fit.solution.StatusCauses`)."""
        s = self.solutions
        km = self.batch.kappa_max[np.asarray(s.c, np.int64)]
        return StatusCauses.of(s.w, km, s.constraint, s.multiplier, self.cfg.fit.constraint_tol)

    def with_load_time(self, seconds: float) -> SweepResult:
        """This result with ``seconds`` of anatomy loading (units, repair, centre line), timed by
        the caller (the CLI, a cohort's patient), as ``timings_s["aorta"]`` and in its total."""
        t = self.timings_s
        return replace(self, timings_s={**t, "aorta": seconds, "total": t.get("total", 0.0) + seconds})

    def mesh_batch(self, rows=None) -> MeshBatch:
        """The configurations' mesh templates (padded to the design space's sizes), packed on
        first use when the sweep did not keep them; ``rows`` (sorted configuration indices):
        only those configurations' templates, in that order (not kept)."""
        if rows is not None:
            return self._pack_meshes([list(self.batch.configurations)[i] for i in rows])
        return self.meshes if self.meshes is not None else self._all_meshes

    @functools.cached_property
    def _all_meshes(self) -> MeshBatch:  # cached in the instance's __dict__: frozen fields untouched
        return self._pack_meshes(list(self.batch.configurations))

    def _pack_meshes(self, configs) -> MeshBatch:
        pads = design_space_pads(self.cfg)
        return pack_meshes(configs, self.cfg.design.mesh_resolution_mm, n_vertices=pads.V, n_rings=pads.R)

    def catheter_points(self, idx=None) -> np.ndarray:
        """(n, P, 3) float64 mm: the catheter centre lines of problems ``idx`` (default all),
        NaN padding; recomputed from the solutions unless the sweep kept them."""
        idx = np.arange(self.n_problems) if idx is None else np.asarray(idx, np.int64)
        if self.points is not None:
            return self.points[idx]
        dtype = self.cfg.fit.array_dtype
        sol = self.solutions
        return catheter_points(self.batch, self.aorta.centerline, sol.c[idx], sol.j[idx], sol.q[idx], sol.w[idx], dtype)


def load_aorta(cfg: SweepConfig) -> Aorta:
    """The anatomy named by ``cfg.aorta`` (see :func:`~jaxcath.anatomy.load.load_anatomy`)."""
    with stage_progress("loading the anatomy (units, repair, centre line)", cfg.output.progress):
        return load_anatomy(cfg.aorta)


@contextlib.contextmanager
def stage_progress(desc: str, enabled: bool):
    """A one-step ``tqdm.auto`` bar for a long stage without steps of its own (it shows that
    something runs, and for how long), or nothing when ``enabled`` is false."""
    bar = progress_bar(1, desc, enabled, unit="stage")
    try:
        yield
    finally:
        if bar is not None:
            bar.update(1)
            bar.close()


def progress_bar(total: int, desc: str, enabled: bool, unit: str = "lane"):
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
    use), ``pads`` (the design space's sizes, :class:`~.stages.SpacePads`: one posing program
    for any subset), ``J``
    (positions per configuration, padded) and ``ranges`` (each block's configuration rows)."""

    problems: Problems
    solver: LaneSolver
    pads: SpacePads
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
) -> tuple[dict, BlockRecord]:
    """Block ``k`` of ``plan`` solved (:func:`~.blocks.solve_block`, eq. (10) against ``scene``)
    and, given a store ``sink``, written into it. Returns its grids and its record."""
    rows = plan.ranges[k]
    sol, record = solve_block(cfg, plan.problems, plan.solver, scene, rows, plan.pads, progress)
    grids = sol.to_grids(plan.problems.batch, aorta.centerline, rows, plan.J)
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
        (:func:`jaxcath.commands.sweep.block_runner`: tasks on an :class:`~jaxcath.execute.Executor`,
        a Dask cluster); they are then read back. Needs ``store``. This process then neither
        compiles the solver nor builds the ray-casting scene.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    with timed(timings, "aorta"):
        aorta = aorta if aorta is not None else load_aorta(cfg)
    size = estimate_study(cfg, [aorta.centerline])  # before enumerating anything
    if log is not None:
        log(f"size: {size.describe()}")
    check_budget(cfg.limits, size)
    if remote is not None and store is None:
        raise ValueError("run_sweep: remote blocks need a store to be written into")
    with timed(timings, "problems"):
        plan = plan_sweep(cfg, aorta, allow_short)
    problems = plan.problems
    if problems.short[0]:
        aorta = replace(aorta, notes=aorta.notes + (problems.short[0],))
    timings["compile"] = 0.0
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
    n_lanes = problems.n * cfg.fit.lanes_per_problem
    bar = progress_bar(n_lanes, "fit", cfg.output.progress)
    parts: list[Solutions] = []
    records: list[BlockRecord] = []
    resumed = 0
    timings.update(fit=0.0, meshes=0.0, penetration=0.0)  # the blocks' sums
    try:
        elsewhere: dict[int, BlockRecord] = {}  # blocks solved just now by other processes: their records
        if remote is not None and problems.n:
            assert sink is not None  # remote blocks need a store (checked above)
            todo = [k for k in range(len(ranges)) if sink.done(k) is None]
            elsewhere = remote(todo, bar) if todo else {}
            if set(todo) - set(elsewhere):
                raise RuntimeError(
                    f"run_sweep: the remote runner returned no record of blocks {sorted(set(todo) - set(elsewhere))}"
                )
        for k, rows in enumerate(ranges):
            solved_here = False
            if problems.n == 0:  # a short patient: nothing to solve, nothing to store
                grids, record = Solutions.empty(0, K).to_grids(batch, aorta.centerline, rows, plan.J), BlockRecord()
            elif k in elsewhere:  # read back; its marker may not be visible here yet, the task's record is
                assert sink is not None  # only remote blocks are elsewhere, and they need a store
                if why := sink.verify(k, elsewhere[k]):
                    raise JaxcathError(
                        f"block {k}, as a Dask worker wrote it, fails its checksums ({why}); run the "
                        "same command again: it solves that block again"
                    )
                grids, record, solved_here = sink.read_block(k), elsewhere[k], True
            elif sink is not None and (record := sink.done(k)) is not None:  # finished before
                grids, resumed = sink.read_block(k), resumed + 1
                if bar is not None:
                    bar.update(record.lanes)
            else:
                if bar is not None:
                    bar.set_description(f"block {k + 1}/{len(ranges)}: fit, then eq. (10)")
                grids, record = solve_stored_block(cfg, plan, scene, aorta, k, sink, bar)
                solved_here = True
            if solved_here:  # this sweep's work (a resumed block's was an earlier run's)
                for name, v in record.timings_s.items():
                    timings[name] += v
            parts.append(Solutions.from_grids(grids, rows))  # the stored values, also without a store: one path
            records.append(record)
    finally:
        if bar is not None:
            bar.close()
    with timed(timings, "score"):
        counts = {k: sum(r.lane_status_counts.get(str(k), 0) for r in records) for k in STATUS_NAMES}
        result = result_from_blocks(
            cfg,
            batch,
            aorta,
            Solutions.concat(parts, K),
            counts,
            n_lanes=int(sum(r.lanes for r in records)),
            blocks=len(ranges),
            resumed_blocks=resumed,
            recomputed_blocks=tuple(sorted(damaged)),
        )
    return replace(result, timings_s={**timings, "total": time.perf_counter() - t_start})


def _damaged_note(damaged: dict[int, str], n_blocks: int) -> str:
    """One line naming the finished blocks whose chunk files failed their checksums."""
    ks = sorted(damaged)
    which = ", ".join(str(k) for k in ks[:10]) + (", ..." if len(ks) > 10 else "")
    return (
        f"resume: {len(ks)} of {n_blocks} finished blocks fail their checksums and are solved again, not read "
        f"back: block{'s' if len(ks) > 1 else ''} {which} (block {ks[0]}: {damaged[ks[0]]})"
    )


def result_from_blocks(
    cfg: SweepConfig, batch: DesignBatch, aorta: Aorta, flat: Solutions, lane_counts: dict, **extra
) -> SweepResult:
    """A :class:`SweepResult` of every problem's solutions (``flat``, configuration-major), scored
    by eq. (11) with the failed fits unranked; ``lane_counts`` maps each status code to its
    number of lanes. A sweep and a run folder read back (:func:`~jaxcath.output.load.load_run`)
    go through here, so their scores are the same bits."""
    failed = failed_problems(flat.status, flat.objective, flat.penetration)
    scores = score_configurations(batch, flat.c, flat.penetration, flat.w, cfg.score.alpha, cfg.score.beta, failed)
    lane_status = np.repeat(np.array(list(lane_counts), np.int32), list(lane_counts.values()))
    return SweepResult(cfg, batch, None, aorta, flat, scores, lane_status, **extra)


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
    check_budget(cfg.limits, size)
    problems = build_problems(cfg, aortas)
    solver = make_solver(cfg, problems)
    timings["compile"] = solver.compile()

    with timed(timings, "fit"):
        bar = progress_bar(problems.n * cfg.fit.lanes_per_problem, "fit", cfg.output.progress)
        try:
            fits = fit_problems(cfg, problems, solver, bar)
        finally:
            if bar is not None:
                bar.close()
        fits = fits._replace(best=fix_roll(problems, fits.best))
    with timed(timings, "centerlines"):
        points = pose_centerlines(problems, fits.best)
    with timed(timings, "meshes"):
        pads = design_space_pads(cfg)  # the design space's mesh sizes: one posing program for any subset
        meshes = pack_meshes(problems.configs, cfg.design.mesh_resolution_mm, n_vertices=pads.V, n_rings=pads.R)
    shared = time.perf_counter() - t_start

    results = []
    for p, a in enumerate(aortas):
        t_p = time.perf_counter()
        tp = dict(timings)
        with timed(tp, "penetration"):
            m = problems.patient == p
            best = fits.best.slice(m)
            pen, n_out, n_past = penetrate_patient(cfg.penetration, problems, meshes, a, p, best)
        with timed(tp, "score"):
            scores = score_patient(cfg.score, problems, p, best, pen)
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
                solutions=best._replace(penetration=pen, n_outside=n_out, n_past_end=n_past),
                scores=scores,
                lane_status=fits.lane_status[lanes_p],
                timings_s=tp,
                n_lanes=int(lanes_p.sum()),
                points=points[m],
            )
        )
    return results
