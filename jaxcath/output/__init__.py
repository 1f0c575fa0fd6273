"""What a study leaves on disk: claimed run folders (staging, then renamed into place), the
result store written block by block, a run folder's files and manifest, reading a run back,
and the catheter mesh export. The drawings in them are :mod:`jaxcath.report`'s; the per-command
folders (cohort, sensitivity, optimize) are written next to their commands (:mod:`jaxcath.commands`).
"""

from .export import export_mesh, verify_run
from .load import load_run
from .rundir import trajectory_arrays, write_run
from .staging import RunFolder, claim_run_folder, new_run_id
from .store import ResultStore, open_store

__all__ = [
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
]
