"""Mechanics: the catheter as a quasi-static elastic rod (docs/mechanics.md).

:mod:`.rod` (the discrete elastic rod: unknowns, parameters, frames, energy), :mod:`.frames`
(its gradient-safe geometry), :mod:`.banded` (the banded Hessian and its block Cholesky
solve), :mod:`.newton` (the per-lane Newton solver with load continuation and statuses) and
:mod:`.case` (the ``jaxcath rod`` case file). Part 1: no wall contact yet (the solver takes a
per-node energy term for it).
"""

from .banded import Banded
from .case import RodCase, load_case
from .newton import ROD_STATUS_NAMES, NewtonOptions, RodSolution, RodStatus, load_steps, solve, solve_rods
from .rod import Frames, RodParams, RodShape, energy, node_arc_length, straight, uniform_rod

__all__ = [
    "Banded",
    "RodCase",
    "load_case",
    "ROD_STATUS_NAMES",
    "NewtonOptions",
    "RodSolution",
    "RodStatus",
    "load_steps",
    "solve",
    "solve_rods",
    "Frames",
    "RodParams",
    "RodShape",
    "energy",
    "node_arc_length",
    "straight",
    "uniform_rod",
]
