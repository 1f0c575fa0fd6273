"""Catheter mesh templates: closed, outward-wound components; ring posing equals per-vertex posing."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.catheter.mesh import mesh_template, pose_mesh, pose_vertices
from jaxcath.config import ComponentsConfig, DesignConfig


@pytest.mark.slow
def test_components_closed_outward_and_ring_posing_matches():
    c = next(x for x in enumerate_configurations(ComponentsConfig(), DesignConfig()) if x.name == "mvmif-40-10")
    b = pack_designs([c], DesignConfig(), n_actuators=2)
    t = mesh_template(c, 1.1)
    q = jnp.array([0.9, 0.1, -0.3, 0.2])
    q = q / jnp.linalg.norm(q)
    w = jnp.array([[0.03, 0.01], [-0.02, 0.05]])
    o = jnp.array([1.0, 2.0, 3.0])
    per_vertex = pose_vertices(
        q[None],
        o[None],
        w[None],
        jnp.array(b.part_length[:1]),
        jnp.array(b.part_actuator[:1]),
        jnp.array(t.part[None]),
        jnp.array(t.s[None]),
        jnp.array(t.radial[None]),
    )[0]
    ring, _ = pose_mesh(
        q,
        o,
        w,
        jnp.array(b.part_length[0]),
        jnp.array(b.part_actuator[0]),
        jnp.array(t.ring_part),
        jnp.array(t.ring_s),
        jnp.array(t.ring),
        jnp.array(t.radial),
    )
    np.testing.assert_allclose(ring, per_vertex, atol=1e-4)
    m = trimesh.Trimesh(np.asarray(ring, float), t.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent
    parts = m.split(only_watertight=False)
    assert len(parts) == len(c.parts) and all(p.volume > 0 for p in parts)


def test_template_rings_equal_a_global_unique_over_the_whole_mesh():
    """The templates are built from cached per-part surfaces; their rings equal the brute-force
    definition (distinct (part, arc length, radius) triples of the whole mesh, sorted), and the
    faces index the concatenated vertices."""
    configs = enumerate_configurations(ComponentsConfig(), DesignConfig())
    for c in configs[::9]:
        t = mesh_template(c, 1.1)
        rr = np.round(np.hypot(t.radial[:, 0], t.radial[:, 1]), 9)
        keys, inv = np.unique(np.stack([t.part, np.round(t.s, 9), rr], axis=1), axis=0, return_inverse=True)
        np.testing.assert_array_equal(t.ring, inv.reshape(-1))
        np.testing.assert_array_equal(t.ring_part, keys[:, 0])
        np.testing.assert_array_equal(t.ring_s, keys[:, 1])
        np.testing.assert_array_equal(t.ring_radius, keys[:, 2])
        assert t.faces.min() == 0 and t.faces.max() == len(t.s) - 1
        # every part's faces stay within that part's vertices
        assert np.all(t.part[t.faces] == t.part[t.faces[:, :1]])
