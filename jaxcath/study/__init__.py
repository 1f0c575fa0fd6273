"""The design study: its size before it runs, the sweep's stages (problems, starts, the
neighbour pass, posing and eq. 10, eq. 11), cohorts over several patients, sensitivities
through the fit and continuous designs.
"""

from ..fields.sdf import SdfGrid, build_sdf, sample_sdf, sdf_penetration
from .cohort import cohort_table, expand_patients, patient_names, run_cohort
from .estimate import StudySize, check_budget, count_configurations, estimate_study
from .optimize import OptimizeRun, run_optimize
from .score import failed_problems, score_configurations
from .sensitivity import Sensitivity, sensitivities
from .sweep import SweepResult, load_aorta, run_study, run_sweep

__all__ = [
    "cohort_table",
    "expand_patients",
    "patient_names",
    "run_cohort",
    "StudySize",
    "check_budget",
    "count_configurations",
    "estimate_study",
    "failed_problems",
    "score_configurations",
    "SweepResult",
    "load_aorta",
    "run_study",
    "run_sweep",
    "OptimizeRun",
    "run_optimize",
    "SdfGrid",
    "build_sdf",
    "sample_sdf",
    "sdf_penetration",
    "Sensitivity",
    "sensitivities",
]
