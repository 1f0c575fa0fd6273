"""Anatomy: the :class:`Aorta` container, the built-in aorta, loading a patient's lumen (units,
repair, centre line), SynthAorta cases, centre-line extraction, vessel ends and the lumen grid.
"""

from .aorta import Aorta
from .builtin import builtin_aorta
from .centerline import CenterlineResult, extract_centerline, find_vessel_ends
from .load import anatomy_name, load_anatomy, load_surface
from .synthaorta import read_synthaorta
from .transform import transform_anatomy

__all__ = [
    "Aorta",
    "builtin_aorta",
    "CenterlineResult",
    "extract_centerline",
    "find_vessel_ends",
    "anatomy_name",
    "load_anatomy",
    "load_surface",
    "read_synthaorta",
    "transform_anatomy",
]
