"""The ``jaxcath`` commands, one module each: its argument parser (``add_parser``), its runner
(``run``) and the folder it writes. :mod:`jaxcath.cli` only dispatches to them.

``sweep`` (and its blocks as tasks on a cluster), ``cohort`` (:mod:`.cohort_run` streams the
patients, :mod:`.cohort_folder` writes the cohort's own files), ``sensitivity``, ``optimize``,
``centerline``, ``export`` and ``rod`` (one elastic rod's equilibrium, :mod:`jaxcath.mechanics`).
"""

from . import centerline, cohort, export, optimize, rod, sensitivity, sweep
from .cohort_folder import write_cohort, write_cohort_files
from .cohort_run import run_cohort_folder, run_patient
from .optimize import write_optimized
from .sensitivity import write_sensitivity
from .sweep import block_runner

#: In the order ``jaxcath --help`` lists them.
COMMANDS = (sweep, cohort, sensitivity, optimize, centerline, export, rod)

__all__ = [
    "COMMANDS",
    "write_cohort",
    "write_cohort_files",
    "run_cohort_folder",
    "run_patient",
    "write_optimized",
    "write_sensitivity",
    "block_runner",
]
