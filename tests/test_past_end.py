"""Caps are not walls (issue 27): a catheter vertex past a vessel end is not penetration.

The faces that close a vessel's ends (the caps repair adds to an open mesh, the flat cut faces of
a closed segmentation, the built-in tube's end disks) bound the modelled piece of the vessel; they
are not its wall. Checked on a closed straight tube (radius 10 mm, |z| <= 100, analytic), through
the loading of an open and of a closed tube, and through a sweep on a tube whose centre line
starts at the access cap.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import SMALL_OVERRIDES
from helpers import run_cli
from test_penetration import R, brute_force, fine_tube

from jaxcath.anatomy.aorta import Aorta
from jaxcath.anatomy.builtin import builtin_aorta
from jaxcath.config import ComponentsConfig, load_config
from jaxcath.meshes.geometry import point_triangle_distance
from jaxcath.meshes.scene import AortaScene
from jaxcath.study.stages import first_position

H = 200.0


@pytest.fixture(scope="module")
def tube():
    """The closed tube with its two fan caps (its last 2 x 128 faces) marked as ends."""
    m = fine_tube()
    ends = np.arange(len(m.faces) - 2 * 128, len(m.faces))
    return m, AortaScene(m.vertices, m.faces, ends), ends


def test_through_the_cap_is_past_the_end_not_penetration(tube):
    m, scene, _ = tube
    z = 80.2 + 0.4 * np.arange(60)  # along the axis, out through the top cap by 3.8 mm
    pts = np.column_stack([np.full_like(z, 2.0), np.full_like(z, -1.0), z])
    d_p, n_out, n_past = scene.penetration(pts[None], np.ones((1, len(pts)), bool))
    assert d_p[0] == 0.0 and n_out[0] == 0
    assert n_past[0] == np.sum(z > H / 2) > 0
    # without the ends marked, the same points are penetration (eq. 10 as before)
    d_all, n_all, n_none = AortaScene(m.vertices, m.faces).penetration(pts[None], np.ones((1, len(pts)), bool))
    assert n_all[0] == n_past[0] and d_all[0] > 0 and n_none[0] == 0


def test_through_the_wall_is_still_penetration(tube):
    m, scene, _ = tube
    z = np.linspace(-30.0, 30.0, 120)
    r = R + 2.0 - (z / 30.0) ** 2 * 6.0  # out through the side wall by 2 mm, and back in
    pts = np.column_stack([r * np.cos(0.3), r * np.sin(0.3), z])
    d_p, n_out, n_past = scene.penetration(pts[None], np.ones((1, len(pts)), bool))
    ref, ref_n = brute_force(pts, m.vertices)
    assert n_out[0] == ref_n > 0 and n_past[0] == 0
    assert d_p[0] == pytest.approx(ref, rel=1e-9)


def test_both_at_once_and_the_contacts(tube):
    """A mesh through the wall near the end and another past the cap: each counted once, where
    it belongs, and the contact map (``contacts``) sees only the wall."""
    _, scene, _ = tube
    wall = np.array([[10.5, 0.0, 90.0], [10.8, 0.0, 92.0], [0.0, 0.0, 50.0]])
    past = np.array([[1.0, 1.0, 100.5], [0.0, 2.0, 102.0], [0.0, 0.0, 99.0]])
    res = scene.penetration(np.stack([wall, past]), np.ones((2, 3), bool))
    np.testing.assert_array_equal(res.n_out, [2, 0])
    np.testing.assert_array_equal(res.n_past, [0, 2])
    assert res.d_p[0] > 0 and res.d_p[1] == 0
    out, _ = scene.contacts(np.stack([wall, past]), np.ones((2, 3), bool))
    np.testing.assert_array_equal(out, [[True, True, False], [False, False, False]])


def test_end_clearance_against_the_planes(tube):
    m, _, ends = tube
    cl = np.column_stack([np.zeros(21), np.zeros(21), np.linspace(-99.93, 99.93, 21)])
    a = Aorta(m.vertices, m.faces, cl, "tube", end_faces=ends)
    np.testing.assert_allclose(a.end_clearance(), H / 2 - np.abs(cl[:, 2]), atol=1e-9)
    assert np.all(np.isinf(Aorta(m.vertices, m.faces, cl, "tube").end_clearance()))


def test_point_triangle_distance_against_open3d():
    import open3d as o3d

    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(2)
    pts = rng.normal(size=(2000, 3)) * 1.5
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(m.vertices.astype(np.float32)), o3d.core.Tensor(m.faces.astype(np.uint32)))
    ref = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    np.testing.assert_allclose(point_triangle_distance(pts, m.vertices[m.faces]), ref, atol=1e-5)
    degenerate = np.array([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])  # a sliver: its edges
    np.testing.assert_allclose(point_triangle_distance(np.array([[0.5, 1, 0], [3, 0, 0]]), degenerate), [1, 1])


def test_first_position_clears_the_access_cap(tube):
    """A centre line starting 0.07 mm from the cap: the positions start where a ball of the
    largest component radius (the valve, 3 mm) around q_j clears every end face."""
    m, _, ends = tube
    z = np.arange(-99.93, 99.0, 2.0)
    a = Aorta(m.vertices, m.faces, np.column_stack([np.zeros_like(z), np.zeros_like(z), z]), "tube", end_faces=ends)
    j0 = first_position(a, ComponentsConfig())
    assert j0 == 2 and a.end_clearance()[j0] >= 3.0 > a.end_clearance()[j0 - 1]
    assert first_position(builtin_aorta(), ComponentsConfig()) == 0  # its tube goes on 5 mm past the line


@pytest.mark.slow
def test_loaded_surfaces_know_their_ends(tmp_path):
    """An open tube gets caps, and they are its ends; a closed one keeps its flat cut faces as
    ends; the built-in aorta's end disks; a run folder's aorta.ply keeps them (load_run)."""
    from jaxcath.anatomy.load import load_anatomy

    m = fine_tube()
    side = m.faces[: len(m.faces) - 2 * 128]
    open_stl, closed_stl = tmp_path / "open.stl", tmp_path / "closed.stl"
    trimesh.Trimesh(m.vertices, side, process=False).export(open_stl)
    m.export(closed_stl)
    for stl in (open_stl, closed_stl):
        a = load_anatomy(load_config(None, [f"aorta.mesh={stl}", "aorta.units=mm"]).aorta)
        assert a.end_faces is not None and len(a.end_faces) > 0, stl.name
        centroids = a.vertices[a.faces[a.end_faces]].mean(axis=1)
        np.testing.assert_allclose(np.abs(centroids[:, 2]), H / 2, atol=1e-3)  # every end face on a cap
        cap_area = trimesh.Trimesh(a.vertices, a.faces[a.end_faces], process=False).area
        assert cap_area == pytest.approx(2 * np.pi * R * R, rel=0.01), stl.name  # both caps whole
    b = builtin_aorta()
    assert len(b.end_faces) > 0 and np.all(b.end_faces >= len(b.faces) - len(b.end_faces))


@pytest.mark.slow
def test_sweep_on_a_tube_from_its_cap(tmp_path):
    """A sweep on an open tube whose centre line starts at the cap the repair added: no
    configuration has outside vertices at its first position, none pokes past the access cap,
    and the run folder's aorta.ply carries the ends back (load_run)."""
    from jaxcath.output.load import load_run

    m = fine_tube(height=H)
    stl = tmp_path / "open.stl"
    trimesh.Trimesh(m.vertices, m.faces[: len(m.faces) - 2 * 128], process=False).export(stl)
    root = tmp_path / "outputs"
    rc, _, err = run_cli(
        [
            "sweep",
            *SMALL_OVERRIDES,
            f"aorta.mesh={stl}",
            "aorta.units=mm",
            f"output.root={root}",
            "output.run_id=t",
            "output.figures=false",
        ]
    )
    assert rc in (0, 3), err
    run = load_run(root / "t")
    assert run.aorta.end_faces is not None and len(run.aorta.end_faces) > 0
    cl = run.aorta.centerline
    assert abs(cl[0, 2]) > H / 2 - 1.0  # the centre line does start at the cap
    for c in np.unique(run.c):
        first = np.flatnonzero(run.c == c)[np.argmin(run.j[run.c == c])]
        assert run.n_outside[first] == 0 and run.n_past_end[first] == 0, run.batch.names[c]
        assert run.aorta.end_clearance(cl[run.j[first]][None])[0] >= 3.0
    assert np.all(run.n_past_end >= 0)
    man = json.loads((root / "t" / "manifest.json").read_text())
    assert man["status_counts"]["non_finite"] == 0


def test_sdf_surrogate_past_an_end_is_not_penetration(tube):
    """The differentiable surrogate (optimize's) agrees: no penalty just past a cap, the same
    penalty through the side wall."""
    import jax.numpy as jnp

    from jaxcath.fields.sdf import build_sdf, sample_sdf

    m, _, ends = tube
    plain = build_sdf(m.vertices, m.faces, spacing_mm=1.0, band_mm=4.0)
    capped = build_sdf(m.vertices, m.faces, spacing_mm=1.0, band_mm=4.0, end_faces=ends)
    past = np.array([[1.0, 2.0, 101.5], [0.0, -3.0, -102.0]])
    wall = np.array([[11.5, 0.0, 20.0], [0.0, -12.0, -40.0]])
    s = lambda g, p: np.asarray(sample_sdf(jnp.asarray(g.values), g.origin, g.spacing, jnp.asarray(p)))
    assert np.all(s(plain, past) > 1.0) and np.all(s(capped, past) < 0.0)
    np.testing.assert_allclose(s(capped, wall), s(plain, wall))
    np.testing.assert_allclose(s(capped, wall), [1.5, 2.0], atol=0.3)
