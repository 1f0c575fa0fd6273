"""What a study is drawn as: the PNG figures, the score chart of a large sweep, the
self-contained HTML reports, the VTK files for ParaView and 3D Slicer, and the figures of the
cohort, sensitivity and optimize folders. Every function draws from a result into a folder it
is given; claiming, staging and committing that folder is :mod:`jaxcath.output`'s job.

The PNG modules (:mod:`.figures`, :mod:`.run_figures`, :mod:`.score_chart`) import matplotlib
(about 1 s) at their top: import them by name when drawing; this package does not, so
``import jaxcath`` does not load matplotlib.
"""

from .command_figures import plot_cohort, plot_optimized, plot_tornado
from .html import aorta_figure, top_rows, write_cohort_report, write_report
from .notes import trust_note, versions
from .profiles import positions_mm, problem_bending
from .vtk_files import write_vtk_files

__all__ = [
    "plot_cohort",
    "plot_optimized",
    "plot_tornado",
    "aorta_figure",
    "top_rows",
    "write_cohort_report",
    "write_report",
    "trust_note",
    "versions",
    "positions_mm",
    "problem_bending",
    "write_vtk_files",
]
