"""What a study leaves behind: claimed run folders written whole, cohort folders, figures, and
the catheter mesh export.
"""

from .cohort import plot_cohort, write_cohort
from .export import export_mesh, verify_run
from .rundir import trajectory_arrays, write_run
from .staging import RunFolder, claim_run_folder, new_run_id

__all__ = ["plot_cohort", "write_cohort", "export_mesh", "verify_run", "trajectory_arrays", "write_run", "RunFolder",
           "claim_run_folder", "new_run_id"]
