"""Catheter mesh templates: closed, outward-wound components; ring posing equals per-vertex posing."""

import jax.numpy as jnp
import numpy as np
import trimesh

from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.catheter.mesh import mesh_template, pose_mesh, pose_vertices
from jaxcath.config import ComponentsConfig, DesignConfig


def test_components_closed_outward_and_ring_posing_matches():
    c = next(x for x in enumerate_configurations(ComponentsConfig(), DesignConfig()) if x.name == "mvmif-40-10")
    b = pack_designs([c], DesignConfig(), n_actuators=2)
    t = mesh_template(c, 1.1)
    q = jnp.array([0.9, 0.1, -0.3, 0.2])
    q = q / jnp.linalg.norm(q)
    w = jnp.array([[0.03, 0.01], [-0.02, 0.05]])
    o = jnp.array([1.0, 2.0, 3.0])
    per_vertex = pose_vertices(q[None], o[None], w[None], jnp.array(b.part_length[:1]), jnp.array(b.part_actuator[:1]),
                               jnp.array(t.part[None]), jnp.array(t.s[None]), jnp.array(t.radial[None]))[0]
    ring, _ = pose_mesh(q, o, w, jnp.array(b.part_length[0]), jnp.array(b.part_actuator[0]), jnp.array(t.ring_part),
                        jnp.array(t.ring_s), jnp.array(t.ring), jnp.array(t.radial))
    np.testing.assert_allclose(ring, per_vertex, atol=1e-4)
    m = trimesh.Trimesh(np.asarray(ring, float), t.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent
    parts = m.split(only_watertight=False)
    assert len(parts) == len(c.parts) and all(p.volume > 0 for p in parts)
