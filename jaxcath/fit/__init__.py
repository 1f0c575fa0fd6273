"""The fit of eq. (4) under (5)-(9): objective, initial guesses, solver options and results,
problem data, the solver's method (``loop``, written once over a layout's ``SolverOps``), its
per-problem reference layout, the lane-minor layout and the host runner.

Dependencies inside the room run one way: ``objective`` and ``solution`` (no package imports
but kinematics), ``loop``, ``lane_chain`` -> ``lanes`` -> ``problem`` -> ``reference`` and ``runner``.
"""

from .initial import START_KINDS, geometric_starts, neighbour_starts, positions
from .lanes import Lanes, solve_lanes
from .problem import Problem, SweepData, centerline_offsets, gather_lanes, gather_problem, make_sweep_data, window_size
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
