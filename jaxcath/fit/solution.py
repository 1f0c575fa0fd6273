"""What the solver is told and what it returns: options, state, per-lane results, statuses.

Shared by the per-problem reference kernel (:mod:`~jaxcath.fit.reference`) and the lane-minor
one (:mod:`~jaxcath.fit.lanes`). Static options (:class:`FitOptions`) are part of the compiled
program; the iteration counts are not (they are traced arguments of the solve functions, so
one program serves the first pass and the cheaper neighbour passes).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..config import FitConfig

__all__ = [
    "Status",
    "CONVERGED",
    "ITERATION_LIMIT",
    "NON_FINITE",
    "INFEASIBLE",
    "STATUS_NAMES",
    "FitOptions",
    "SolverState",
    "LaneResult",
    "usable",
    "status_code",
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
    constraint: T(z)u0 . dq_j / |dq_j|; status: :class:`Status` (int32); accepted: accepted steps.
    """

    q: Any
    w: Any
    objective: Any
    solver_objective: Any
    constraint: Any
    status: Any
    accepted: Any


def usable(objective, status):
    """Lanes or problems whose fit may be kept (numpy): finite and feasible."""
    return (status != NON_FINITE) & (status != INFEASIBLE) & np.isfinite(objective)


def status_code(finite, cval, pred, cost, mu, opts: FitOptions):
    """:class:`Status` per lane from the final state (any shape, elementwise).

    Converged means the last step's predicted relative decrease was below ``ftol`` (first-order
    stationary in the LM metric), the cost vanished, or no step can make progress any more.
    """
    converged = (pred <= opts.ftol) | (cost <= 1e-10) | (mu >= 1e8)
    status = jnp.where(
        ~finite,
        int(NON_FINITE),
        jnp.where(
            cval < -opts.constraint_tol, int(INFEASIBLE), jnp.where(converged, int(CONVERGED), int(ITERATION_LIMIT))
        ),
    )
    return status.astype(jnp.int32)
