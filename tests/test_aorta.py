"""Tests for the built-in procedural aorta (jaxcath.anatomy.builtin) and polyline resampling."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from jaxcath.anatomy import builtin as aorta_mod
from jaxcath.anatomy.aorta import Aorta
from jaxcath.anatomy.builtin import builtin_aorta
from jaxcath.polyline import resample_polyline


@pytest.fixture(scope="module")
def aorta0() -> Aorta:
    return builtin_aorta(seed=0)


def _circumradius(c: np.ndarray) -> np.ndarray:
    """Radius (M-2,) of the circle through each three consecutive points of c (M, 3)."""
    p, q, r = c[:-2], c[1:-1], c[2:]
    a = np.linalg.norm(q - p, axis=1)
    b = np.linalg.norm(r - q, axis=1)
    d = np.linalg.norm(r - p, axis=1)
    area2 = np.linalg.norm(np.cross(q - p, r - p), axis=1)
    return a * b * d / (2.0 * np.maximum(area2, 1e-300))


def _tangents(c: np.ndarray) -> np.ndarray:
    t = np.gradient(c, axis=0)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def _perp_dirs(t: np.ndarray, n_dir: int = 12) -> np.ndarray:
    """(n_dir, M, 3) unit directions perpendicular to the tangents t (M, 3)."""
    u = np.cross(t, [0.3, 0.5, 0.8])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(t, u)
    ang = np.linspace(0.0, 2 * np.pi, n_dir, endpoint=False)
    return np.cos(ang)[:, None, None] * u + np.sin(ang)[:, None, None] * w


def _plane_fit(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit normal and max distance of points p (n, 3) from their least-squares plane."""
    q = p - p.mean(axis=0)
    normal = np.linalg.svd(q)[2][2]
    return normal, float(np.abs(q @ normal).max())


def _arclength(c: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])


# ----------------------------------------------------------------------------- counts
def test_counts_and_length(aorta0):
    a = aorta0
    assert a.centerline.shape == (113, 3)
    assert a.radius is not None and a.radius.shape == (113,)
    assert abs(a.centerline_length_mm - 445.0) < 5.0
    assert 80_000 <= len(a.vertices) <= 120_000
    assert a.vertices.dtype == np.float64 and a.faces.dtype == np.int64
    assert a.centerline.dtype == np.float64 and a.radius.dtype == np.float64
    assert len(a.faces) == 2 * len(a.vertices) - 4  # closed genus-0 triangulation
    np.testing.assert_allclose(a.centerline[0], 0.0, atol=1e-9)  # origin at access end
    spacing = np.linalg.norm(np.diff(a.centerline, axis=0), axis=1)
    assert np.all(np.abs(spacing - 3.97) < 0.05)


def test_other_resolutions():
    a = builtin_aorta(seed=0, spacing_mm=2.5, mesh_spacing_mm=2.0)
    assert len(a.centerline) == 179  # round(445 / 2.5) + 1
    m = trimesh.Trimesh(a.vertices, a.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0


# ------------------------------------------------------------------------------- mesh
def test_mesh_closed_and_outward(aorta0):
    a = aorta0
    m = trimesh.Trimesh(a.vertices, a.faces, process=False)
    assert m.is_watertight
    assert m.is_winding_consistent
    assert m.volume > 0
    # volume ~ integral of pi r^2 along the centre line + the two 5 mm extensions
    s = _arclength(a.centerline)
    r2 = a.radius**2
    expected = np.pi * (np.sum(0.5 * (r2[1:] + r2[:-1]) * np.diff(s)) + 5.0 * (r2[0] + r2[-1]))
    assert abs(m.volume / expected - 1.0) < 0.02
    assert len(np.unique(a.faces)) == len(a.vertices)  # no unused vertices


def test_occupancy_inside_outside(aorta0):
    o3d = pytest.importorskip("open3d")
    a = aorta0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(a.vertices.astype(np.float32)), o3d.core.Tensor(a.faces.astype(np.uint32)))

    def occ(p):
        return scene.compute_occupancy(o3d.core.Tensor(p.reshape(-1, 3).astype(np.float32))).numpy()

    assert np.all(occ(a.centerline) == 1)
    dirs = _perp_dirs(_tangents(a.centerline))
    assert np.all(occ(a.centerline + 1.2 * a.radius[:, None] * dirs) == 0)
    assert np.all(occ(a.centerline + 0.8 * a.radius[:, None] * dirs) == 1)


def test_nearest_vertex_matches_radius(aorta0):
    a = aorta0
    c, r = a.centerline, a.radius
    tree = cKDTree(a.vertices)
    dist, _ = tree.query(c)
    # the planar end caps lie 5 mm beyond the end points: closer than the wall for the
    # few points within about one radius of an end, which are checked below instead
    s = _arclength(c)
    away = (s + 5.0 > 1.1 * r) & (s[-1] - s + 5.0 > 1.1 * r)
    assert away.sum() >= len(c) - 8
    assert np.all(np.abs(dist[away] / r[away] - 1.0) < 0.10)
    # everywhere (ends included): nearest vertex within the cross-section slab
    t = _tangents(c)
    for i in range(len(c)):
        idx = tree.query_ball_point(c[i], 1.5 * r[i])
        d = a.vertices[idx] - c[i]
        in_slab = np.abs(d @ t[i]) < 1.0
        assert in_slab.any()
        assert abs(np.linalg.norm(d[in_slab], axis=1).min() / r[i] - 1.0) < 0.10


# ----------------------------------------------------------------------- determinism
def test_deterministic():
    a, b = builtin_aorta(seed=0), builtin_aorta(seed=0)
    for f in ("vertices", "faces", "centerline", "radius"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.name == b.name


@pytest.mark.parametrize("seed", [1, 2])
def test_other_seeds_differ_but_valid(aorta0, seed):
    a = builtin_aorta(seed=seed)
    assert np.abs(a.centerline - aorta0.centerline).max() > 1.0
    assert len(a.centerline) == 113 and abs(a.centerline_length_mm - 445.0) < 5.0
    m = trimesh.Trimesh(a.vertices, a.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert _circumradius(a.centerline).min() > 25.0


def test_other_seed_builds():
    a = builtin_aorta(seed=3)
    assert len(a.centerline) == 113 and abs(a.centerline_length_mm - 445.0) < 1.0


# ---------------------------------------------------------------------------- anatomy
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_min_radius_of_curvature(seed):
    a = builtin_aorta(seed=seed)
    roc = _circumradius(a.centerline)
    assert roc.min() > 25.0
    assert np.all(a.radius[1:-1] / roc < 0.8)  # rings cannot self-intersect


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_arch_non_planar(seed):
    a = builtin_aorta(seed=seed)
    marks = aorta_mod._landmarks_mm()
    s = np.linspace(0.0, 445.0, len(a.centerline))
    # the whole turn: top of the straight descending aorta -> arch -> ascending -> valve
    _, dev = _plane_fit(a.centerline[s >= marks["top"]])
    assert dev > 4.0
    # anatomical arch (isthmus -> brachiocephalic): plane rotated 30-50 deg from sagittal
    normal, _ = _plane_fit(a.centerline[(s >= marks["isthmus"]) & (s <= marks["brachiocephalic"])])
    angle = np.degrees(np.arccos(abs(normal[0])))  # sagittal plane normal = x
    assert 30.0 <= angle <= 50.0


def test_arch_apex_and_orientation(aorta0):
    c = aorta0.centerline
    apex = int(np.argmax(c[:, 2]))
    assert 28.0 < _circumradius(c)[apex - 1] < 42.0
    marks = aorta_mod._landmarks_mm()
    s = np.linspace(0.0, 445.0, len(c))
    desc = c[(s > marks["hiatus"]) & (s < marks["top"])]
    assert np.all(np.diff(desc[:, 2]) > 0)  # rises along the spine
    asc = c[s > marks["brachiocephalic"]]
    assert np.all(np.diff(asc[:, 2]) < 0)  # ascending aorta traversed downwards
    top = c[np.argmin(np.abs(s - marks["top"]))]
    # arch runs from posterior-left (descending) to anterior-right (ascending)
    bct = c[np.argmin(np.abs(s - marks["brachiocephalic"]))]
    assert bct[1] - top[1] > 20.0 and top[0] - bct[0] > 20.0
    assert c[-1][2] > 200.0  # valve well above the abdominal start


def test_segments_and_radius_profile(aorta0):
    marks = aorta_mod._landmarks_mm()
    lengths = {
        "abdominal": marks["hiatus"],
        "descending": marks["isthmus"] - marks["hiatus"],
        "arch": marks["brachiocephalic"] - marks["isthmus"],
        "ascending": marks["valve"] - marks["brachiocephalic"],
    }
    assert 125 < lengths["abdominal"] < 160 and 160 < lengths["descending"] < 210
    assert 55 < lengths["arch"] < 95 and 50 <= lengths["ascending"] <= 60
    r = aorta0.radius
    s = np.linspace(0.0, 445.0, len(r))
    abd = r[s < marks["hiatus"]]
    assert 8.5 < abd.min() and abd.max() < 10.6
    desc = r[(s > marks["hiatus"]) & (s < marks["isthmus"])]
    assert 10.4 < desc.min() and desc.max() < 12.1
    arch = r[(s > marks["isthmus"]) & (s < marks["brachiocephalic"])]
    assert 11.7 < arch.min() and arch.max() < 14.6 and 12.5 < np.median(arch) < 13.5
    asc = r[s > marks["brachiocephalic"]]
    assert 15.0 < asc.max() < 17.0
    assert abs(r[-1] - 12.0) < 0.2  # annulus
    # smooth: < 0.75 mm radius change per mm (steepest at the sinus -> annulus taper)
    assert np.abs(np.diff(r)).max() < 0.75 * 3.97


# ----------------------------------------------------------------- resample_polyline
def test_resample_straight_line():
    a, b = np.array([1.0, -2.0, 3.0]), np.array([31.0, 38.0, -7.0])  # length sqrt(2600)
    u = np.sort(np.concatenate([[0.0, 1.0], np.random.default_rng(0).uniform(0, 1, 17)]))
    pts = a + u[:, None] * (b - a)
    length = np.linalg.norm(b - a)
    out = resample_polyline(pts, 3.97)
    n = round(length / 3.97)
    assert out.shape == (n + 1, 3)
    np.testing.assert_allclose(out, a + np.linspace(0, 1, n + 1)[:, None] * (b - a), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), length / n, rtol=1e-9)
    np.testing.assert_array_equal(out[0], pts[0])
    np.testing.assert_array_equal(out[-1], pts[-1])
    # fewer than one spacing: the two end points only
    np.testing.assert_allclose(resample_polyline(pts, 10 * length), pts[[0, -1]])


def test_resample_circle_arc():
    radius, theta = 50.0, 2.0  # arc length 100 mm
    phi = np.linspace(0.0, theta, 20001)
    pts = np.stack([radius * np.cos(phi), radius * np.sin(phi), 5.0 * np.ones_like(phi)], axis=1)
    out = resample_polyline(pts, 3.97)
    n = round(radius * theta / 3.97)
    assert out.shape == (n + 1, 3)
    phik = np.linspace(0.0, theta, n + 1)
    exact = np.stack([radius * np.cos(phik), radius * np.sin(phik), np.full_like(phik, 5.0)], axis=1)
    np.testing.assert_allclose(out, exact, atol=1e-4)
    chord = np.linalg.norm(np.diff(out, axis=0), axis=1)
    np.testing.assert_allclose(chord, 2 * radius * np.sin(theta / (2 * n)), rtol=1e-5)
    np.testing.assert_array_equal(out[[0, -1]], pts[[0, -1]])


def test_resample_rejects_bad_input():
    with pytest.raises(ValueError):
        resample_polyline(np.zeros((1, 3)), 1.0)
    with pytest.raises(ValueError):
        resample_polyline(np.zeros((4, 3)), 1.0)  # zero length
    with pytest.raises(ValueError):
        resample_polyline(np.eye(3), 0.0)


# ---------------------------------------------------------------------- dataclass
def test_aorta_dataclass():
    c = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 12.0]])
    a = Aorta(vertices=np.zeros((4, 3)), faces=[[0, 1, 2]], centerline=c, name="toy")
    assert a.radius is None and a.faces.dtype == np.int64
    assert a.centerline_length_mm == pytest.approx(17.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.name = "other"
    with pytest.raises(ValueError):
        Aorta(np.zeros((4, 2)), np.zeros((1, 3), int), c, "bad")
    with pytest.raises(ValueError):
        Aorta(np.zeros((4, 3)), np.zeros((1, 3), int), c, "bad", radius=np.ones(2))
