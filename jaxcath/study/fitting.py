"""Stages 3-4b of the sweep (:mod:`~jaxcath.study.stages` has the others): the fit of every
problem from its starts, with the bookkeeping of the lanes it solved.

3. :func:`solve_starts` - every problem from each geometric start, the best one kept;
4. :func:`neighbour_pass` - every problem again from its neighbours' solutions, the better kept;
4b. :func:`finish` - only the kept solutions continued (the polish), the unconverged again with
   more steps, packed into fresh chunks.

:func:`fit_problems` is their chain. The start bookkeeping (:func:`select_best`, :func:`take`)
works on the solver's :class:`~jaxcath.fit.solution.LaneResult` s (several lanes per problem,
numpy); what it keeps, one per problem, is a :class:`~jaxcath.fit.solution.Solutions`
(:func:`merge`), which the later stages take and return whole.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import FitConfig, SweepConfig
from ..fit.initial import START_KINDS, geometric_starts, neighbour_starts
from ..fit.runner import LaneSolver
from ..fit.solution import ITERATION_LIMIT, LaneResult, Solutions, usable
from .stages import Problems

__all__ = [
    "Fits",
    "fit_problems",
    "solve_starts",
    "neighbour_guesses",
    "neighbour_pass",
    "finish",
    "geometric_guesses",
    "select_best",
    "take",
    "merge",
]


class Fits(NamedTuple):
    """The kept solution of every problem: ``best`` (:class:`~jaxcath.fit.solution.Solutions`,
    the solver's dtypes, eq. (10) not yet computed), ``lane_status`` (every lane's status, pass
    by pass) and ``lane_patient`` (its patient)."""

    best: Solutions
    lane_status: np.ndarray
    lane_patient: np.ndarray


def select_best(result: LaneResult, n_start: int) -> np.ndarray:
    """(N,) index of each problem's best start among its ``n_start`` consecutive lanes: the
    lowest solver objective among finite, feasible lanes (else the lowest finite one)."""
    obj = result.solver_objective.reshape(-1, n_start)
    ok = usable(obj, result.status.reshape(-1, n_start))
    key = np.where(ok, obj, np.inf)
    fallback = np.where(np.isfinite(obj), obj, np.inf) + 1e30
    return np.argmin(np.where(ok.any(axis=1, keepdims=True), key, fallback), axis=1)


def take(result: LaneResult, idx: np.ndarray, n_start: int) -> LaneResult:
    """The lanes ``idx`` (N,) picks, one per problem of ``n_start`` consecutive lanes."""
    rows = np.arange(len(idx)) * n_start + idx
    return LaneResult(*(np.asarray(x)[rows] for x in result))


def merge(best: Solutions, cand: Solutions) -> Solutions:
    """Where the candidate is better (usable and lower solver objective), take it."""

    def key(r):
        return np.where(usable(r.solver_objective, r.status), r.solver_objective, np.inf)

    return best.where(key(cand) < key(best), cand)


def geometric_guesses(fit: FitConfig, problems: Problems) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The configured geometric starts (``fit.starts``): their kinds (S,) (indices into
    :data:`~jaxcath.fit.initial.START_KINDS`), q0 (N, S, 4) and w0 (N, S, K, 2) 1/mm."""
    kinds = np.array([START_KINDS.index(k) for k in fit.start_kinds])
    starts = [
        geometric_starts(cl, problems.batch, problems.c[problems.patient == p], problems.j[problems.patient == p])
        for p, cl in enumerate(problems.centerlines)
    ]
    q0 = np.concatenate([s[0] for s in starts])[:, kinds]  # problems are grouped by patient, in order
    w0 = np.concatenate([s[1] for s in starts])[:, kinds]
    return kinds, q0, w0


def solve_starts(cfg: SweepConfig, problems: Problems, solver: LaneSolver, progress=None) -> Fits:
    """Stage 3: every problem from each configured geometric start (``fit.starts``), with
    ``fit.iterations`` x ``fit.outer_iterations`` steps and no polish (:func:`finish` polishes
    the kept one); the best start is kept."""
    kinds, q0, w0 = geometric_guesses(cfg.fit, problems)
    N, S, K = problems.n, len(kinds), cfg.design.max_actuators
    lanes = solver.solve(
        np.repeat(problems.c, S),
        np.repeat(problems.jg, S),
        q0.reshape(N * S, 4),
        w0.reshape(N * S, K, 2),
        cfg.fit.iterations,
        cfg.fit.outer_iterations,
        progress,
        polish=0,
    )
    idx = select_best(lanes, S)
    best = Solutions.from_lanes(take(lanes, idx, S), problems.c, problems.j, kinds[idx].astype(np.int32))
    return Fits(best, lanes.status, np.repeat(problems.patient, S))


def neighbour_guesses(problems: Problems, fits: Fits) -> tuple[np.ndarray, np.ndarray]:
    """q (N, 2, 4) and w (N, 2, K, 2): each problem's neighbours' kept solutions (j-1, j+1 of
    the same configuration and patient; its own where there is none)."""
    return neighbour_starts(problems.c, problems.jg, fits.best.q, fits.best.w)


def neighbour_pass(
    cfg: SweepConfig,
    problems: Problems,
    solver: LaneSolver,
    fits: Fits,
    progress=None,
    guesses: tuple[np.ndarray, np.ndarray] | None = None,
) -> Fits:
    """Stage 4 (``fit.neighbour_passes`` times): every problem restarted from the solutions at
    positions j-1 and j+1 (:func:`neighbour_guesses`, unless ``guesses`` gives them) with
    ``fit.neighbour_iterations`` x ``fit.neighbour_rounds`` steps; a better result replaces
    the kept one."""
    N, K = problems.n, cfg.design.max_actuators
    qn, wn = guesses if guesses is not None else neighbour_guesses(problems, fits)
    lanes = solver.solve(
        np.repeat(problems.c, 2),
        np.repeat(problems.jg, 2),
        qn.reshape(N * 2, 4),
        wn.reshape(N * 2, K, 2),
        cfg.fit.neighbour_iterations,
        cfg.fit.neighbour_rounds,
        progress,
        polish=0,
    )
    idx = select_best(lanes, 2)
    kind = START_KINDS.index("previous") + idx.astype(np.int32)
    best = merge(fits.best, Solutions.from_lanes(take(lanes, idx, 2), problems.c, problems.j, kind))
    return Fits(
        best,
        np.concatenate([fits.lane_status, lanes.status]),
        np.concatenate([fits.lane_patient, np.repeat(problems.patient, 2)]),
    )


def finish(cfg: SweepConfig, problems: Problems, solver: LaneSolver, fits: Fits, progress=None) -> Fits:
    """Stage 4b: each problem's kept solution continued, one lane per problem, warm (its q, w and
    eq. (6)'s multiplier): ``fit.polish_iterations`` point-to-point steps (eq. (4) as written;
    without a polish, ``fit.iterations`` steps in one more round), then up to
    ``fit.finish_passes`` times again, with twice the steps each time, for only the problems still
    at the iteration limit. The finish's result replaces the kept one (every step it accepts
    lowers the objective it ends on), and its status is the problem's.

    Why the polish runs here and not in every lane: only the kept start's polish survives, so
    polishing the others was wasted work; and re-running only the unconverged problems, packed
    into fresh chunks, is the early exit of converged lanes, so a chunk is not held to its
    slowest lane's step count.
    """
    f = cfg.fit
    polish = solver.opts.polish_iterations if solver.opts.segment else 0
    steps = polish or f.iterations
    best, idx = fits.best, np.arange(problems.n)
    statuses, patients = [fits.lane_status], [fits.lane_patient]
    for k in range(f.finish_passes + 1):
        if not len(idx):
            break
        lanes = solver.solve(
            problems.c[idx],
            problems.jg[idx],
            np.asarray(best.q)[idx],
            np.asarray(best.w)[idx],
            0 if polish else steps,
            0 if polish else 1,
            progress if k == 0 else None,
            polish=steps if polish else 0,
            lam0=np.nan_to_num(np.asarray(best.multiplier)[idx]),
        )
        best = best.put(idx, Solutions.from_lanes(lanes, problems.c[idx], problems.j[idx], best.start_kind[idx]))
        statuses.append(lanes.status)
        patients.append(problems.patient[idx])
        idx = idx[lanes.status == ITERATION_LIMIT]
        steps *= 2
    return Fits(best, np.concatenate(statuses), np.concatenate(patients))


def fit_problems(cfg: SweepConfig, problems: Problems, solver: LaneSolver, progress=None) -> Fits:
    """Stages 3-4b: the geometric starts (:func:`solve_starts`), ``fit.neighbour_passes``
    neighbour passes (:func:`neighbour_pass`) and the finish (:func:`finish`)."""
    fits = solve_starts(cfg, problems, solver, progress)
    for _ in range(cfg.fit.neighbour_passes):
        fits = neighbour_pass(cfg, problems, solver, fits, progress)
    return finish(cfg, problems, solver, fits, progress)
