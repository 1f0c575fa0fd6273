"""Eq. (10) on analytic geometry: a closed straight tube of radius 10 mm, axis z, |z| <= H/2.

Inside/outside is analytic (r > 10 or |z| > H/2 is outside); the nearest aorta-mesh vertex is
found by brute force over all mesh vertices. Test points keep clear of the wall by more than
the polygon's sagitta (the mesh is a polygon inscribed in the circle), so the two agree.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxcath.anatomy.builtin import builtin_aorta
from jaxcath.catheter.design import make_configuration, pack_designs
from jaxcath.catheter.mesh import mesh_template, pose_vertices
from jaxcath.config import ComponentsConfig, DesignConfig
from jaxcath.fields.sdf import build_sdf, sdf_penetration
from jaxcath.meshes.scene import AortaScene, check_watertight

R = 10.0


def fine_tube(height=200.0, ring_step=1.0, sections=128):
    """Closed tube, radius R, axis z: rings every ``ring_step`` mm, fan caps; vertex k of every
    ring at angle 2 pi k / sections."""
    n_rings = int(round(height / ring_step)) + 1
    z = np.linspace(-height / 2, height / 2, n_rings)
    phi = 2 * np.pi * np.arange(sections) / sections
    ring = np.stack([R * np.cos(phi), R * np.sin(phi)], axis=1)
    verts = np.concatenate(
        [np.column_stack([np.tile(ring, (n_rings, 1)), np.repeat(z, sections)]), [[0, 0, z[0]], [0, 0, z[-1]]]]
    )
    ids = np.arange(n_rings * sections).reshape(n_rings, sections)
    a, b = ids[:-1], np.roll(ids[:-1], -1, axis=1)
    c, d = np.roll(ids[1:], -1, axis=1), ids[1:]
    side = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    bot, top = len(verts) - 2, len(verts) - 1
    r0, r1 = ids[0], ids[-1]
    caps = np.concatenate(
        [
            np.stack([np.full(sections, bot), np.roll(r0, -1), r0], 1),
            np.stack([np.full(sections, top), r1, np.roll(r1, -1)], 1),
        ]
    )
    return trimesh.Trimesh(verts, np.concatenate([side, caps]), process=False)


@pytest.fixture(scope="module")
def coarse():
    m = trimesh.creation.cylinder(radius=R, height=200.0, sections=256)
    assert m.is_watertight
    return m, AortaScene(m.vertices, m.faces)


@pytest.fixture(scope="module")
def fine():
    m = fine_tube()
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(math.pi * R * R * 200.0, rel=1e-3)  # outward, closed
    return m, AortaScene(m.vertices, m.faces)


def brute_force(points, mesh_vertices, height=200.0, mask=None):
    """Eq. (10) by definition, for one mesh (n, 3) -> (d_p, n_outside)."""
    pts = np.asarray(points, float)
    mask = np.ones(len(pts), bool) if mask is None else mask
    r = np.hypot(pts[:, 0], pts[:, 1])
    out = ((r > R) | (np.abs(pts[:, 2]) > height / 2)) & mask
    q = pts[out]
    d2 = ((q[:, None, :] - mesh_vertices[None, :, :]) ** 2).sum(-1).min(axis=1) if len(q) else np.zeros(0)
    return float(d2.sum()), int(out.sum())


def assert_clear_of_wall(points, height=200.0, band=1e-2):
    r = np.hypot(points[:, 0], points[:, 1])
    near_side = (np.abs(r - R) < band) & (np.abs(points[:, 2]) <= height / 2 + band)
    near_cap = (np.abs(np.abs(points[:, 2]) - height / 2) < band) & (r <= R + band)
    assert not np.any(near_side | near_cap), "test points too close to the wall to be unambiguous"


# ----------------------------------------------------------------------------- (a) inside


def test_inside_points_give_zero(coarse, fine):
    rng = np.random.default_rng(0)
    n = 5000
    rr = 9.9 * np.sqrt(rng.uniform(size=n))
    ph = rng.uniform(0, 2 * np.pi, n)
    pts = np.column_stack([rr * np.cos(ph), rr * np.sin(ph), rng.uniform(-99.9, 99.9, n)])
    for _, scene in (coarse, fine):
        assert not scene.outside(pts).any()
        d_p, n_out, _ = scene.penetration(pts[None], np.ones((1, n), bool))
        assert d_p[0] == 0.0 and n_out[0] == 0


def test_outside_classification(coarse):
    _, scene = coarse
    pts = np.array([[10.1, 0, 0], [0, -10.5, 50], [0, 0, 100.2], [3, 4, -101], [7, 7, 0], [0, 0, 0]])
    np.testing.assert_array_equal(scene.outside(pts), [True, True, True, True, False, False])


# ----------------------------------------------------------------------------- (b) crossing the wall


def _crossing_catheter(depth, n=120):
    """A catheter-like polyline from the axis out through the wall at z = 0 and back in: its
    radius peaks at R + depth (parabolic bulge), z from -30 to 30 mm, plus a tilt in angle."""
    z = np.linspace(-30.0, 30.0, n)
    r = R + depth - (z / 30.0) ** 2 * (depth + 4.0)
    ph = 0.3 + 0.01 * z
    return np.column_stack([r * np.cos(ph), r * np.sin(ph), z])


@pytest.mark.parametrize("depth", [0.5, 2.0, 5.0])
def test_crossing_matches_brute_force(coarse, fine, depth):
    pts = _crossing_catheter(depth)
    assert_clear_of_wall(pts)
    for mesh, scene in (coarse, fine):
        d_p, n_out, _ = scene.penetration(pts[None], np.ones((1, len(pts)), bool))
        ref, ref_n = brute_force(pts, mesh.vertices)
        assert n_out[0] == ref_n > 0
        assert d_p[0] == pytest.approx(ref, rel=1e-9)


def test_through_the_cap_matches_brute_force(fine):
    mesh, scene = fine
    z = 80.2 + 0.4 * np.arange(60)  # along the axis, out through the top cap by 3.8 mm
    pts = np.column_stack([np.full_like(z, 2.0), np.full_like(z, -1.0), z])
    assert_clear_of_wall(pts)
    d_p, n_out, _ = scene.penetration(pts[None], np.ones((1, len(pts)), bool))
    ref, ref_n = brute_force(pts, mesh.vertices)
    assert n_out[0] == ref_n == np.sum(z > 100.0)
    assert d_p[0] == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("depth", [0.3, 1.0, 2.5, 4.0])
def test_closed_form_on_vertex_columns(fine, depth):
    """Points on a vertex column (angle 2 pi k / sections, z on a ring) at radius R + t: the
    nearest vertex is the one just inside, at distance exactly t, so d_p = sum t^2."""
    _, scene = fine
    k = 17
    phi = 2 * np.pi * k / 128
    z = np.arange(-10.0, 11.0)  # ring positions (1 mm rings)
    t = depth * (1.0 - (z / 11.0) ** 2)  # depth profile, deepest (= depth) at z = 0
    inside = np.column_stack([np.full(5, 3.0), np.zeros(5), np.arange(5.0)])
    pts = np.concatenate([np.column_stack([(R + t) * np.cos(phi), (R + t) * np.sin(phi), z]), inside])
    assert_clear_of_wall(pts)
    d_p, n_out, _ = scene.penetration(pts[None], np.ones((1, len(pts)), bool))
    assert n_out[0] == len(z)
    assert d_p[0] == pytest.approx(np.sum(t**2), rel=1e-9)


def test_closed_form_within_mesh_spacing(fine):
    """Anywhere on the side: t <= nearest-vertex distance <= t + (half-diagonal of a mesh cell)."""
    mesh, scene = fine
    rng = np.random.default_rng(1)
    n = 2000
    t = rng.uniform(0.05, 6.0, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    pts = np.column_stack([(R + t) * np.cos(ph), (R + t) * np.sin(ph), rng.uniform(-90, 90, n)])
    assert scene.outside(pts).all()
    d = np.sqrt(scene.nearest_sq(pts))
    arc = 2 * np.pi * R / 128
    half_diag = 0.5 * math.hypot(arc * (R + 6.0) / R, 1.0)
    assert np.all(d >= t - 1e-9)
    assert np.all(d <= t + half_diag)
    d_p, _, _ = scene.penetration(pts[None], np.ones((1, n), bool))
    assert np.sum(t**2) <= d_p[0] <= np.sum((t + half_diag) ** 2)


# ----------------------------------------------------------------------------- (c) mask, NaN, batching


def test_mask_nan_and_batch_rows(coarse):
    mesh, scene = coarse
    base = _crossing_catheter(2.0)
    V = len(base)
    ref, ref_n = brute_force(base, mesh.vertices)
    far = np.array([50.0, 0.0, 0.0])  # far outside: would add 40^2 if counted

    b = np.repeat(base[None], 5, axis=0)
    mask = np.ones((5, V), bool)
    b[1, -3:] = far  # row 1: outside padding, masked -> ignored
    mask[1, -3:] = False
    b[2, -2:] = np.nan  # row 2: NaN padding, masked -> ignored
    mask[2, -2:] = False
    b[3, 7] = [np.nan, 0.0, 0.0]  # row 3: a real NaN vertex -> NaN
    mask[4] = False  # row 4: all padding -> 0
    d_p, n_out, _ = scene.penetration(b, mask)

    assert d_p[0] == pytest.approx(ref) and n_out[0] == ref_n
    r1, n1 = brute_force(base, mesh.vertices, mask=mask[1])
    assert d_p[1] == pytest.approx(r1) and n_out[1] == n1 and n1 <= ref_n
    r2, n2 = brute_force(base, mesh.vertices, mask=mask[2])
    assert d_p[2] == pytest.approx(r2) and n_out[2] == n2
    assert np.isnan(d_p[3])
    assert d_p[4] == 0.0 and n_out[4] == 0


def test_check_watertight_rejects_open_tube():
    from jaxcath.errors import JaxcathError

    m = trimesh.creation.cylinder(radius=R, height=50.0, sections=32)
    check_watertight(m.vertices, m.faces, "closed")  # no error
    keep = np.abs(m.face_normals[:, 2]) < 0.5  # drop the caps
    with pytest.raises(JaxcathError, match="open-tube.*watertight"):
        check_watertight(m.vertices, m.faces[keep], "open-tube")


# ----------------------------------------------------------------------------- (d) SDF surrogate


@pytest.mark.slow
def test_sdf_surrogate_approaches_eq10():
    """The signed-distance surrogate (jaxcath.fields.sdf, tested on its own in test_sdf.py)
    against eq. (10) on a fine tube, whose vertices are dense enough that the nearest vertex
    and the nearest surface point are nearly the same distance away."""
    m = fine_tube(height=60.0)
    scene = AortaScene(m.vertices, m.faces)
    grid = build_sdf(m.vertices, m.faces, spacing_mm=0.5)
    vals = jnp.asarray(grid.values)
    pts = _crossing_catheter(3.0, n=60) * np.array([1.0, 1.0, 0.6])  # z in [-18, 18]
    assert_clear_of_wall(pts, height=60.0)
    hard, n_out, _ = scene.penetration(pts[None], np.ones((1, len(pts)), bool))
    assert n_out[0] > 0 and hard[0] > 1.0
    jp = jnp.asarray(pts, jnp.float32)
    mask = jnp.ones(len(pts), bool)
    sharp = float(sdf_penetration(vals, grid.origin, grid.spacing, jp, mask))  # sum max(sdf, 0)^2
    soft = [
        float(sdf_penetration(vals, grid.origin, grid.spacing, jp, mask, sharpness=k)) for k in (2.0, 8.0, 50.0, 200.0)
    ]
    assert soft[0] > soft[1] > soft[2] >= soft[3] > 0  # softplus(kx)/k decreases to max(x, 0)
    assert soft[3] == pytest.approx(sharp, rel=1e-3)
    assert sharp == pytest.approx(hard[0], rel=0.03)


# ----------------------------------------------------------------------------- (e) catheter mesh


@pytest.fixture(scope="module")
def straight_catheter():
    """mvif-20 posed straight with the identity quaternion (along +x from the origin), then
    turned rigidly so that its axis is the tube's axis z and centred on z = 0."""
    comps, design = ComponentsConfig(), DesignConfig()
    conf = make_configuration(1, (20.0,), (), comps)
    assert conf.name == "mvif-20"
    b = pack_designs([conf], design, n_actuators=1)
    t = mesh_template(conf, design.mesh_resolution_mm)
    f = lambda a: jnp.asarray(np.asarray(a)[None], jnp.float32)
    v = np.asarray(
        pose_vertices(
            f([1.0, 0.0, 0.0, 0.0]),
            f([0.0, 0.0, 0.0]),
            f(np.zeros((1, 2))),
            f(b.part_length[0]),
            jnp.asarray(b.part_actuator[:1]),
            jnp.asarray(t.part[None]),
            f(t.s),
            f(t.radial),
        )
    )[0].astype(np.float64)
    L = conf.length_mm
    # straight along +x, radius <= the valve's 3 mm
    assert v[:, 0].min() == pytest.approx(0.0, abs=1e-4) and v[:, 0].max() == pytest.approx(L, abs=1e-3)
    assert np.hypot(v[:, 1], v[:, 2]).max() == pytest.approx(3.0, abs=1e-4)
    assert trimesh.Trimesh(v, t.faces, process=False).is_watertight
    # (x, y, z) -> (y, z, x - L/2): a proper rotation (cyclic permutation) and a shift
    return np.column_stack([v[:, 1], v[:, 2], v[:, 0] - L / 2])


@pytest.mark.slow
def test_catheter_mesh_penetration_grows_with_shift(fine, straight_catheter):
    mesh, scene = fine
    shifts = [0.0, 6.5, 7.3, 7.6, 8.3, 8.7, 9.7]  # no vertex within 0.01 mm of the wall
    pen, outs = [], []
    for s in shifts:
        v = straight_catheter + np.array([s, 0.0, 0.0])
        assert_clear_of_wall(v, band=1e-3)
        d_p, n_out, _ = scene.penetration(v[None], np.ones((1, len(v)), bool))
        ref, ref_n = brute_force(v, mesh.vertices)
        assert n_out[0] == ref_n
        assert d_p[0] == pytest.approx(ref, rel=1e-9, abs=1e-12)
        depth = s + 3.0 - R  # the valve's outermost vertex pokes out by this much
        if depth <= 0:
            assert d_p[0] == 0.0 and n_out[0] == 0
        else:
            assert d_p[0] > 0
            out = v[scene.outside(v)]
            deepest = np.sqrt(scene.nearest_sq(out)).max()
            assert depth - 1e-4 <= deepest <= depth + 0.5  # nearest vertex within a mesh cell
        pen.append(d_p[0])
        outs.append(n_out[0])
    assert np.all(np.diff(pen) >= 0) and pen[-1] > pen[2] > 0
    assert np.all(np.diff(outs) >= 0) and outs[-1] > outs[2]


def test_builtin_aorta_centerline_inside():
    a = builtin_aorta(seed=0, spacing_mm=6.0, mesh_spacing_mm=1.0)
    scene = AortaScene(a.vertices, a.faces)
    assert not scene.outside(a.centerline).any()
    # a point 2 mm beyond the lumen radius, perpendicular to the centre line, is outside
    i = len(a.centerline) // 2
    t = a.centerline[i + 1] - a.centerline[i - 1]
    n = np.cross(t, [0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    p = a.centerline[i] + (a.radius[i] + 2.0) * n
    d_p, n_out, _ = scene.penetration(p[None, None], np.ones((1, 1), bool))
    assert n_out[0] == 1 and 2.0 - 0.05 <= math.sqrt(d_p[0]) <= 2.0 + 1.0
