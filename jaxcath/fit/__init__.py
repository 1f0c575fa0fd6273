"""The fit of eq. (4) under (5)-(9): objective, initial guesses, solver options and results,
problem data, the solver's method (``loop``, written once over a layout's ``SolverOps``), its
per-problem reference layout, the lane-minor layout and the host runner.

Dependencies inside the room run one way: ``objective`` and ``solution`` (no package imports
but kinematics), ``loop``, ``lane_chain`` -> ``problem`` -> ``lanes``, ``reference`` -> ``runner``.
"""

from .initial import START_KINDS, geometric_starts, neighbour_starts, positions
from .lanes import solve_lanes
from .problem import (
    Lanes,
    Problem,
    SweepData,
    centerline_offsets,
    gather_lanes,
    gather_problem,
    make_sweep_data,
    to_lanes,
    window_size,
)
from .reference import residuals_and_jacobian, solve_problem
from .runner import LaneSolver, default_workers, solver_compiler_options
from .solution import (
    CONVERGED,
    GRID_FIELDS,
    INFEASIBLE,
    ITERATION_LIMIT,
    NON_FINITE,
    STATUS_NAMES,
    FitOptions,
    LaneResult,
    Solutions,
)

__all__ = [
    "START_KINDS",
    "geometric_starts",
    "neighbour_starts",
    "positions",
    "Lanes",
    "solve_lanes",
    "Problem",
    "SweepData",
    "centerline_offsets",
    "gather_lanes",
    "gather_problem",
    "make_sweep_data",
    "to_lanes",
    "window_size",
    "residuals_and_jacobian",
    "solve_problem",
    "LaneSolver",
    "default_workers",
    "solver_compiler_options",
    "CONVERGED",
    "INFEASIBLE",
    "ITERATION_LIMIT",
    "NON_FINITE",
    "STATUS_NAMES",
    "FitOptions",
    "LaneResult",
    "Solutions",
    "GRID_FIELDS",
]
