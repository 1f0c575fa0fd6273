"""Fields of the vessel wall, built on the host from its mesh and sampled in JAX.

:mod:`.sdf` is the narrow-band signed distance on a regular grid, sampled trilinearly (eq. 10's
differentiable surrogate); :mod:`.spline` is the same grid as a cubic B-spline, twice
continuously differentiable, for contact laws that need a smooth normal and a Hessian.
"""

from .sdf import SdfGrid, build_sdf, inside_voxels, sample_sdf, sdf_penetration
from .spline import SplineField, sample_spline, spline_field, spline_weights

__all__ = [
    "SdfGrid",
    "build_sdf",
    "inside_voxels",
    "sample_sdf",
    "sdf_penetration",
    "SplineField",
    "spline_field",
    "sample_spline",
    "spline_weights",
]
