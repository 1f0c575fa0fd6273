"""What the solver is told and what it returns: options, per-lane results, status codes.

Shared by the per-problem reference kernel (:mod:`~jaxcath.fit`) and the lane-minor one
(:mod:`~jaxcath.lane_solver`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax

#: Status codes per lane/problem.
CONVERGED, ITERATION_LIMIT, NON_FINITE, INFEASIBLE = 0, 1, 2, 3
STATUS_NAMES = {CONVERGED: "converged", ITERATION_LIMIT: "iteration limit",
                NON_FINITE: "non-finite", INFEASIBLE: "infeasible"}


@dataclass(frozen=True)
class FitOptions:
    """Static solver settings (hashable; part of the compiled program)."""

    iterations: int = 3
    outer_iterations: int = 2
    segment: bool = True
    polish_iterations: int = 0
    rho: float = 10.0
    damping: float = 1e-3
    ftol: float = 1e-4
    constraint_tol: float = 1e-3


class LaneResult(NamedTuple):
    """Per-lane solution: q (4,), w (K, 2) 1/mm, objective (solver's F, mm^2), objective_point
    (eq. 4 point-to-point as written, mm^2), constraint (value of T(z)u0 . dq_j / |dq_j|),
    status (int), accepted (number of accepted steps)."""

    q: jax.Array
    w: jax.Array
    objective: jax.Array
    objective_point: jax.Array
    constraint: jax.Array
    status: jax.Array
    accepted: jax.Array
