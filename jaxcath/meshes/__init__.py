"""Surface meshes: reading and writing (STL, OBJ, PLY, OFF, GLB, VTP, VTK), topology and
geometry, repair (caps, thick walls, fins) and the Open3D ray-casting scene.

Host-side numpy, trimesh and Open3D; nothing here runs in JAX.
"""

from .io import MESH_EXTENSIONS, detect_units, read_centerline, read_mesh, write_vtk, write_vtp
from .repair import Cap, RepairReport, load_mesh, repair_mesh, validate_mesh
from .scene import AortaScene, check_watertight

__all__ = [
    "MESH_EXTENSIONS",
    "detect_units",
    "read_centerline",
    "read_mesh",
    "write_vtk",
    "write_vtp",
    "Cap",
    "RepairReport",
    "load_mesh",
    "repair_mesh",
    "validate_mesh",
    "AortaScene",
    "check_watertight",
]
