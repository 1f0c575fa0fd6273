"""What the solver is told and what it returns: options, state, per-lane results, statuses,
and the per-problem record every later stage passes on (:class:`Solutions`).

Shared by the per-problem reference kernel (:mod:`~jaxcath.fit.reference`) and the lane-minor
one (:mod:`~jaxcath.fit.lanes`). Static options (:class:`FitOptions`) are part of the compiled
program; the iteration counts are not (they are traced arguments of the solve functions, so
one program serves the first pass and the cheaper neighbour passes).

:class:`LaneResult` is the kernels' per-lane output (several lanes per problem, one per start).
Once the best start of each problem is kept, the host carries one :class:`Solutions` per
problem, whole, from the stages (:mod:`jaxcath.study.stages`) through a sweep's blocks and its
result store to :func:`~jaxcath.output.load.load_run`; :data:`GRID_FIELDS` says once how each
of its fields is stored.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..catheter.kinematics import paper_eta, w_to_radius_eta
from ..config import FitConfig
from ..polyline import arc_length

__all__ = [
    "Status",
    "CONVERGED",
    "ITERATION_LIMIT",
    "NON_FINITE",
    "INFEASIBLE",
    "STATUS_NAMES",
    "StatusCauses",
    "FitOptions",
    "SolverState",
    "LaneResult",
    "Column",
    "GRID_FIELDS",
    "trailing_shape",
    "Solutions",
    "grid_slots",
    "usable",
    "status_code",
    "is_converged",
]


class Status(IntEnum):
    """Outcome of one lane or problem (stored as int32 in arrays and files)."""

    CONVERGED = 0
    ITERATION_LIMIT = 1
    NON_FINITE = 2
    INFEASIBLE = 3

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", " ").replace("non finite", "non-finite")


CONVERGED, ITERATION_LIMIT, NON_FINITE, INFEASIBLE = (
    Status.CONVERGED,
    Status.ITERATION_LIMIT,
    Status.NON_FINITE,
    Status.INFEASIBLE,
)
#: Status code -> human-readable name ("iteration limit").
STATUS_NAMES = {int(s): s.label for s in Status}

_DEFAULTS = FitConfig()  # one source of defaults: the config


@dataclass(frozen=True)
class FitOptions:
    """Static solver settings (hashable; part of the compiled program and its cache key).

    Defaults are :class:`~jaxcath.config.FitConfig`'s; build them from a config with
    :meth:`from_config`.
    """

    segment: bool = _DEFAULTS.distance == "segment"
    polish_iterations: int = _DEFAULTS.polish_iterations
    rho: float = _DEFAULTS.rho
    damping: float = _DEFAULTS.damping
    ftol: float = _DEFAULTS.ftol
    constraint_tol: float = _DEFAULTS.constraint_tol

    @classmethod
    def from_config(cls, fit: FitConfig) -> FitOptions:
        """The static options of ``cfg.fit`` (the counts stay with the config)."""
        return cls(
            segment=fit.distance == "segment",
            polish_iterations=fit.polish_iterations,
            rho=fit.rho,
            damping=fit.damping,
            ftol=fit.ftol,
            constraint_tol=fit.constraint_tol,
        )


class SolverState(NamedTuple):
    """The LM loop's carry (per lane, or with a trailing lane axis in the lane-minor kernel).

    q : (4,) quaternion; w : (K, 2) 1/mm; corr : the frozen correspondences; cost : mm^2;
    mu : LM damping; lam : eq. (6)'s multiplier; pred : the last step's predicted relative
    decrease; accepted : accepted steps so far.
    """

    q: jax.Array
    w: jax.Array
    corr: Any
    cost: jax.Array
    mu: jax.Array
    lam: jax.Array
    pred: jax.Array
    accepted: jax.Array


class LaneResult(NamedTuple):
    """Per-lane solution (jax arrays from the kernels, numpy arrays from
    :class:`~jaxcath.fit.runner.LaneSolver`).

    q (4,); w (K, 2) 1/mm; objective: eq. (4) point-to-point as written (mm^2);
    solver_objective: what the solver minimised, the objective its starts are ranked by (mm^2);
    constraint: T(z)u0 . dq_j / |dq_j|; status: :class:`Status` (int32); accepted: accepted steps;
    multiplier: eq. (6)'s augmented-Lagrangian multiplier at the end (a warm start resumes it).
    """

    q: Any
    w: Any
    objective: Any
    solver_objective: Any
    constraint: Any
    status: Any
    accepted: Any
    multiplier: Any


class Column(NamedTuple):
    """How one (C, J, ...) grid array of a sweep's results is stored: ``dtype``, ``fill`` (where
    no problem is), ``kind`` (its trailing shape: "" scalar, "4" quaternion, "K" per actuator,
    "K2" bending vector; :func:`trailing_shape`) and ``field``, the :class:`Solutions` field it
    holds ("": derived from the others when written, not read back)."""

    dtype: str
    fill: Any
    kind: str
    field: str


#: The grid arrays of ``results.zarr`` and ``trajectories.npz``, in their file order.
GRID_FIELDS = {
    "position_index": Column("int64", -1, "", "j"),
    "position_mm": Column("float64", np.nan, "", ""),  # arc length at position_index
    "valid": Column("bool", False, "", ""),  # a problem in this slot
    "objective": Column("float64", np.nan, "", "objective"),
    "objective_solver": Column("float64", np.nan, "", "solver_objective"),
    "penetration": Column("float64", np.nan, "", "penetration"),
    "n_outside": Column("int64", 0, "", "n_outside"),
    "n_past_end": Column("int64", 0, "", "n_past_end"),
    "quaternion": Column("float64", np.nan, "4", "q"),
    "radius": Column("float64", np.nan, "K", ""),  # of the bending vector
    "eta": Column("float64", np.nan, "K", ""),  # the paper's bending angle
    "bending_vector": Column("float64", np.nan, "K2", "w"),
    "status": Column("int64", -1, "", "status"),
    "start_kind": Column("int64", -1, "", "start_kind"),
    "constraint": Column("float64", np.nan, "", "constraint"),
    "multiplier": Column("float64", np.nan, "", "multiplier"),  # eq. (6)'s, at the solution
}


def trailing_shape(kind: str, K: int) -> tuple[int, ...]:
    """A :class:`Column` ``kind``'s trailing shape with ``K`` actuator slots."""
    return {"": (), "4": (4,), "K": (K,), "K2": (K, 2)}[kind]


class Solutions(NamedTuple):
    """The kept solution of each of N problems (numpy, host side), configuration-major in a sweep.

    c, j : (N,) configuration and position (index into the patient's centre line); q : (N, 4);
    w : (N, K, 2) 1/mm; objective : (N,) eq. (4) point-to-point as written, mm^2;
    solver_objective : (N,) what the solver minimised and ranked its starts by, mm^2;
    constraint : (N,); status : (N,) :class:`Status`; start_kind : (N,) index into
    :data:`~jaxcath.fit.initial.START_KINDS`; penetration : (N,) eq. (10), mm^2; n_outside : (N,)
    catheter vertices outside the wall; n_past_end : (N,) vertices past a vessel end (not
    penetration); multiplier : (N,) eq. (6)'s multiplier at the solution (a warm start resumes
    it). Eq. (10)'s fields hold their fill values until it is computed.

    The stages keep the solver's dtypes; :meth:`stored` casts to the stored ones
    (:data:`GRID_FIELDS`), which every block, store and run folder holds.
    """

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
    multiplier: np.ndarray

    @staticmethod
    def column(field: str) -> Column:
        """Field ``field``'s :class:`Column` (``c``, the grids' row, has none: int64, fill -1)."""
        return _COLUMNS[field]

    @classmethod
    def empty(cls, n: int, K: int) -> Solutions:
        """``n`` problems' fill values (stored dtypes)."""
        return cls(
            *(np.full((n,) + trailing_shape(col.kind, K), col.fill, col.dtype) for col in map(cls.column, cls._fields))
        )

    @classmethod
    def from_lanes(cls, lanes: LaneResult, c, j, start_kind) -> Solutions:
        """The problems ``c``, ``j`` (N,) solved by ``lanes`` (one kept lane each, the solver's
        dtypes) from starts ``start_kind``; eq. (10)'s fields at their fill values."""
        K = np.shape(lanes.w)[1]
        same = {f: getattr(lanes, f) for f in LaneResult._fields if f in cls._fields}
        return cls.empty(len(c), K)._replace(c=c, j=j, start_kind=start_kind, **same)

    def stored(self) -> Solutions:
        """Every field as its stored dtype (float64, int64)."""
        return Solutions(*(np.asarray(x, self.column(f).dtype) for f, x in zip(self._fields, self)))

    def slice(self, idx) -> Solutions:
        """The problems ``idx`` (an index or mask array)."""
        return Solutions(*(np.asarray(x)[idx] for x in self))

    def put(self, idx: np.ndarray, other: Solutions) -> Solutions:
        """A copy with problems ``idx`` (an index array) replaced by ``other``'s (len(idx) rows)."""
        out = []
        for a, b in zip(self, other):
            a = np.array(a)
            a[idx] = b
            out.append(a)
        return Solutions(*out)

    def where(self, pick: np.ndarray, other: Solutions) -> Solutions:
        """Per problem, ``other``'s solution where ``pick`` (N,) bool, else this one's."""
        sel = lambda a, b: np.where(pick.reshape((-1,) + (1,) * (np.ndim(a) - 1)), b, a)
        return Solutions(*(sel(a, b) for a, b in zip(self, other)))

    @classmethod
    def concat(cls, parts, K: int) -> Solutions:
        """One record of several, in order (``K`` actuator slots: the shape of none)."""
        return cls(*(np.concatenate(x) for x in zip(*parts))) if parts else cls.empty(0, K)

    def to_grids(self, batch, centerline: np.ndarray, rows: slice, J: int) -> dict[str, np.ndarray]:
        """The :data:`GRID_FIELDS` arrays (rows, J, ...) of these problems of configurations
        ``rows`` (of ``batch``, a :class:`~jaxcath.catheter.design.DesignBatch`) on ``centerline``
        (M, 3) mm."""
        C = rows.stop - rows.start
        K = batch.actuator_length.shape[1]
        local = self.c - rows.start
        slot = grid_slots(local, C)
        radius, _ = w_to_radius_eta(self.w)
        mask = batch.actuator_mask[self.c]
        derived = {
            "position_mm": arc_length(np.asarray(centerline, float))[self.j],
            "valid": np.ones(len(local), bool),
            "radius": np.where(mask, radius, np.nan),
            "eta": paper_eta(self.w, mask),
        }
        out = {}
        for name, col in GRID_FIELDS.items():
            g = np.full((C, J) + trailing_shape(col.kind, K), col.fill, col.dtype)
            g[local, slot] = getattr(self, col.field) if col.field else derived[name]
            out[name] = g
        return out

    @classmethod
    def from_grids(cls, grids: dict[str, np.ndarray], rows: slice) -> Solutions:
        """The problems of a block's grids (configuration-major, positions in order); a field an
        older store lacks (``n_past_end``, ``multiplier``) at its fill value."""
        v = np.asarray(grids["valid"])
        n = int(v.sum())
        c = (np.nonzero(v)[0] + rows.start).astype(np.int64)
        by_field = {col.field: name for name, col in GRID_FIELDS.items() if col.field}

        def field(f):
            if by_field[f] in grids:
                return np.asarray(grids[by_field[f]])[v]
            col = cls.column(f)
            return np.full(n, col.fill, col.dtype)

        return cls(c, *(field(f) for f in cls._fields[1:]))


#: Each :class:`Solutions` field's column; ``c`` is the grids' row.
_COLUMNS = {"c": Column("int64", -1, "", "c"), **{col.field: col for col in GRID_FIELDS.values() if col.field}}


def grid_slots(c: np.ndarray, C: int) -> np.ndarray:
    """(N,) each problem's position slot in its configuration's row of a (C, J) grid (problems
    configuration-major, positions in order)."""
    counts = np.bincount(np.asarray(c, np.int64), minlength=C)
    return np.concatenate([np.arange(n) for n in counts]) if len(c) else np.zeros(0, np.int64)


class StatusCauses(NamedTuple):
    """Why problems ended as they did (each (N,) bool, numpy): ``on_bound``, an actuator on its
    curvature bound (eq. (8)); ``hinge_active``, eq. (6) active (``T(z) u0 . d`` at 0 with a
    positive multiplier)."""

    on_bound: np.ndarray
    hinge_active: np.ndarray

    @classmethod
    def of(cls, w, kappa_max, constraint, multiplier, constraint_tol: float) -> StatusCauses:
        """From solutions' w (N, K, 2) 1/mm, their actuators' bounds kappa_max (N, K) 1/mm (0 for
        padding), eq. (6)'s values and multipliers (N,)."""
        norm = np.linalg.norm(np.asarray(w, float), axis=-1)
        km = np.asarray(kappa_max, float)
        on = np.any((km > 0) & (norm >= km * (1 - 1e-4)), axis=-1)
        mult = np.nan_to_num(np.asarray(multiplier, float))
        hinge = (np.abs(np.asarray(constraint, float)) <= constraint_tol) & (mult > 0)
        return cls(on, hinge)

    def describe(self, status: np.ndarray) -> str:
        """One line: counts per status, with how many of each are on a bound or at eq. (6)."""
        status = np.asarray(status)
        parts = []
        for k, name in STATUS_NAMES.items():
            m = status == k
            n = int(m.sum())
            extra = [
                f"{int((m & x).sum())} {label}"
                for x, label in ((self.on_bound, "on a curvature bound"), (self.hinge_active, "at eq. (6)"))
                if (m & x).any()
            ]
            parts.append(f"{n} {name}" + (f" ({', '.join(extra)})" if extra else ""))
        return ", ".join(parts)


def usable(objective, status):
    """Lanes or problems whose fit may be kept (numpy): finite and feasible."""
    return (status != NON_FINITE) & (status != INFEASIBLE) & np.isfinite(objective)


def is_converged(pred, cost, mu, opts: FitOptions):
    """Per lane (any shape): the convergence test of :func:`status_code`, on the state after a
    step (its predicted relative decrease ``pred``, cost and damping ``mu``)."""
    return (jnp.abs(pred) <= opts.ftol) | (cost <= 1e-10) | (mu >= 1e8)


def status_code(finite, cval, pred, cost, mu, opts: FitOptions):
    """:class:`Status` per lane from the final state (any shape, elementwise).

    Converged means the last step's predicted relative decrease (of the step taken, after the
    projection onto eq. (8)'s disk; in magnitude, as a clipped step may predict an increase) was
    below ``ftol`` (first-order stationary in the LM metric), the cost vanished, or no step can
    make progress any more.
    """
    converged = is_converged(pred, cost, mu, opts)
    status = jnp.where(
        ~finite,
        int(NON_FINITE),
        jnp.where(
            cval < -opts.constraint_tol, int(INFEASIBLE), jnp.where(converged, int(CONVERGED), int(ITERATION_LIMIT))
        ),
    )
    return status.astype(jnp.int32)
