"""The catheter: which configurations exist (design), how a configuration bends (kinematics,
in JAX) and its closed surface mesh.
"""

from .design import Configuration, DesignBatch, enumerate_configurations, make_configuration, pack_designs
from .kinematics import arc_transform, chain_points
from .mesh import MeshBatch, mesh_template, pack_meshes, pose_mesh

__all__ = [
    "Configuration",
    "DesignBatch",
    "enumerate_configurations",
    "make_configuration",
    "pack_designs",
    "arc_transform",
    "chain_points",
    "MeshBatch",
    "mesh_template",
    "pack_meshes",
    "pose_mesh",
]
