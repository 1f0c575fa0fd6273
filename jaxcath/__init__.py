"""jaxcath: patient-specific design of multi-component steerable catheters, batched in JAX.

Public API (the rooms are described in ``docs/architecture.md``)
----------------------------------------------------------------
Runtime: :mod:`jaxcath.runtime` (``setup()`` before the first JAX computation in a script).
Configuration: :class:`SweepConfig`, :func:`load_config`.
Design: :func:`enumerate_configurations`, :func:`pack_designs`, :class:`Configuration`.
Anatomy: :class:`Aorta`, :func:`builtin_aorta`, :func:`resample_polyline`, :func:`load_anatomy`,
:func:`read_mesh`, :func:`read_centerline`, :func:`detect_units`, :func:`load_mesh`,
:func:`repair_mesh`, :func:`extract_centerline`, :func:`read_synthaorta`.
Kinematics: :func:`arc_transform`, :func:`chain_points`.
Fit: :class:`FitOptions`, :class:`LaneSolver`, :func:`solve_problem` (one problem; ``vmap`` it),
:func:`solve_lanes` (many, lane axis last; what the sweep runs) on :func:`gather_lanes`' problems.
Study: :func:`run_sweep`, :func:`run_study`, :class:`SweepResult`, :func:`score_configurations`,
:func:`run_cohort`, :func:`cohort_table`, :func:`sensitivities` (gradients through the fit),
:func:`run_optimize` (continuous actuator lengths).
Output: :func:`write_run`, :func:`write_cohort`, :func:`load_run` (a finished run folder back as a
:class:`SweepResult`, catheter points recomputed on demand).
Errors: :class:`JaxcathError`.

Importing jaxcath changes no global state: no XLA flags, no matplotlib backend, no x64 switch.
"""

from . import runtime
from .anatomy import Aorta, builtin_aorta, extract_centerline, load_anatomy, read_synthaorta
from .catheter import Configuration, arc_transform, chain_points, enumerate_configurations, pack_designs
from .commands import write_cohort
from .config import SweepConfig, load_config
from .errors import JaxcathError
from .fit import FitOptions, LaneSolver, gather_lanes, solve_lanes, solve_problem
from .meshes import detect_units, load_mesh, read_centerline, read_mesh, repair_mesh
from .output import load_run, write_run
from .polyline import resample_polyline
from .study import (
    SweepResult,
    cohort_table,
    run_cohort,
    run_optimize,
    run_study,
    run_sweep,
    score_configurations,
    sensitivities,
)

#: The one source of the version: ``pyproject.toml`` reads it (``[tool.setuptools.dynamic]``).
__version__ = "0.2.0"

__all__ = [
    "Aorta",
    "builtin_aorta",
    "resample_polyline",
    "SweepConfig",
    "load_config",
    "Configuration",
    "enumerate_configurations",
    "pack_designs",
    "JaxcathError",
    "FitOptions",
    "LaneSolver",
    "solve_problem",
    "solve_lanes",
    "gather_lanes",
    "arc_transform",
    "chain_points",
    "write_run",
    "score_configurations",
    "SweepResult",
    "run_sweep",
    "run_study",
    "load_anatomy",
    "read_mesh",
    "read_centerline",
    "detect_units",
    "load_mesh",
    "repair_mesh",
    "extract_centerline",
    "read_synthaorta",
    "run_cohort",
    "cohort_table",
    "write_cohort",
    "sensitivities",
    "run_optimize",
    "load_run",
    "runtime",
    "__version__",
]
