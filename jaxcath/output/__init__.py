"""What a study leaves behind: claimed run folders written block by block (the result store),
cohort folders, figures, VTK files, the catheter mesh export, and reading a run back.
"""

from .cohort import plot_cohort, run_cohort_folder, write_cohort
from .export import export_mesh, verify_run
from .load import load_run
from .rundir import trajectory_arrays, write_run
from .staging import RunFolder, claim_run_folder, new_run_id
from .store import ResultStore, open_store
from .vtk_files import write_vtk_files

__all__ = [
    "plot_cohort",
    "run_cohort_folder",
    "write_cohort",
    "export_mesh",
    "verify_run",
    "load_run",
    "trajectory_arrays",
    "write_run",
    "RunFolder",
    "claim_run_folder",
    "new_run_id",
    "ResultStore",
    "open_store",
    "write_vtk_files",
]
