"""Centre-line extraction: closed-form tubes first, then the SynthAorta cases.

Synthetic meshes are swept tubes with flat fan caps (built here) and, for side branches, an
Open3D boolean union of two such tubes. Measured on the 3 SynthAorta cases (refinement 8,
1 mm voxels, 2 cores): centre line -> skeleton polyline mean 0.27-0.30 mm, max 1.5-2.0 mm;
skeleton nodes -> centre line mean 0.62-0.68 mm, max 2.1-2.4 mm (largest at the branch
junctions of the arch, where the medial axis bends toward the branch openings); 1.4-1.8 s
per case.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from jaxcath.anatomy.centerline import CenterlineResult, extract_centerline, find_vessel_ends
from jaxcath.errors import JaxcathError
from jaxcath.meshes.scene import AortaScene, check_watertight
from jaxcath.polyline import arc_length

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SYNTH = DATA / "synthaorta"


# --------------------------------------------------------------------------- meshes
def _frames(path: np.ndarray):
    """Rotation-minimising unit normals (n, 3) x 2 along a polyline (n, 3)."""
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    ref = np.eye(3)[np.argmin(np.abs(t[0]))]
    u = [np.cross(t[0], ref) / np.linalg.norm(np.cross(t[0], ref))]
    for k in range(1, len(t)):
        x = u[-1] - (u[-1] @ t[k]) * t[k]
        u.append(x / np.linalg.norm(x))
    u = np.array(u)
    return u, np.cross(t, u)


def tube(path, radius, n_theta: int = 48):
    """Closed tube mesh swept along ``path`` (n, 3) mm with ``radius`` (scalar or (n,)) mm,
    flat fan caps at both ends, outward-oriented. Returns vertices (V, 3), faces (F, 3)."""
    path = np.asarray(path, float)
    n = len(path)
    r = np.broadcast_to(np.asarray(radius, float), (n,))
    u, w = _frames(path)
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    rings = path[:, None, :] + r[:, None, None] * (
        np.cos(th)[None, :, None] * u[:, None, :] + np.sin(th)[None, :, None] * w[:, None, :]
    )
    v = np.vstack([rings.reshape(-1, 3), path[0], path[-1]])
    c0, c1 = n * n_theta, n * n_theta + 1
    f = []
    for i in range(n - 1):
        for j in range(n_theta):
            a, b = i * n_theta + j, i * n_theta + (j + 1) % n_theta
            f += [[a, b, b + n_theta], [a, b + n_theta, a + n_theta]]
    for j in range(n_theta):
        f.append([c0, (j + 1) % n_theta, j])
        last = (n - 1) * n_theta
        f.append([c1, last + j, last + (j + 1) % n_theta])
    f = np.array(f, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        f = f[:, ::-1].copy()
    return v, f


def line(p0, p1, step: float = 2.0):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    k = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / step)) + 1)
    return p0 + np.linspace(0, 1, k)[:, None] * (p1 - p0)


def union(*meshes):
    """Watertight boolean union of closed meshes (Open3D / VTK), duplicate vertices merged."""
    import open3d as o3d
    import trimesh

    def t(m):
        out = o3d.t.geometry.TriangleMesh()
        out.vertex.positions = o3d.core.Tensor(m[0].astype(np.float32))
        out.triangle.indices = o3d.core.Tensor(m[1].astype(np.int32))
        return out

    acc = t(meshes[0])
    for m in meshes[1:]:
        acc = acc.boolean_union(t(m), tolerance=1e-6)
    tm = trimesh.Trimesh(
        acc.vertex.positions.numpy().astype(float), acc.triangle.indices.numpy().astype(np.int64), process=True
    )
    assert tm.is_watertight and tm.volume > 0
    return np.asarray(tm.vertices), np.asarray(tm.faces, np.int64)


def arc(centre, R, a0, a1, step=1.0):
    """Points on a circle of radius R about ``centre`` in the x-z plane, angle a0 -> a1 (rad)."""
    k = int(np.ceil(abs(a1 - a0) * R / step)) + 1
    a = np.linspace(a0, a1, k)
    return np.asarray(centre, float) + R * np.stack([np.cos(a), 0 * a, np.sin(a)], axis=1)


# --------------------------------------------------------------------------- checks
def centredness(mesh, res: CenterlineResult, skip_mm: float = 0.0) -> np.ndarray:
    """(M,) ratio of each point's wall distance to the maximum wall distance over the disc of
    radius ``res.radius`` in its normal plane (1 = at the maximal inscribed sphere's centre).

    Uses the full surface; points within ``skip_mm`` of an end are given 1.
    """
    scene = AortaScene(*mesh)
    p = res.points
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    ref = np.eye(3)[np.argmin(np.abs(t), axis=1)]
    u = np.cross(t, ref)
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.cross(t, u)
    g = np.linspace(-1, 1, 15)
    a, b = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    keep = a * a + b * b <= 1
    a, b = a[keep], b[keep]
    cand = p[:, None] + res.radius[:, None, None] * (a[None, :, None] * u[:, None] + b[None, :, None] * w[:, None])
    d = scene.inscribed_radius(cand.reshape(-1, 3)).reshape(len(p), -1)
    own = scene.inscribed_radius(p)
    s = arc_length(p)
    ratio = own / np.maximum(d.max(axis=1), own)
    ratio[(s < skip_mm) | (s > s[-1] - skip_mm)] = 1.0
    return ratio


def dist_to_polyline(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) distance from points a (n, 3) to the polyline b (m, 3)."""
    p0, p1 = b[:-1], b[1:]
    d = p1 - p0
    t = np.clip(np.einsum("nmk,mk->nm", a[:, None] - p0[None], d) / np.einsum("mk,mk->m", d, d), 0, 1)
    q = p0[None] + t[..., None] * d[None]
    return np.linalg.norm(a[:, None] - q, axis=2).min(axis=1)


# --------------------------------------------------------------------------- closed form
@pytest.fixture(scope="module")
def cylinder():
    return tube(line([0, 0, 0], [0, 0, 200]), 10.0, n_theta=64)


def test_capped_cylinder_axis(cylinder):
    v, f = cylinder
    check_watertight(v, f, "cyl")
    res = extract_centerline(v, f, name="cyl", spacing_mm=4.0)
    assert len(res.ends) == 2 and all(abs(e.radius - 10) < 0.05 for e in res.ends)
    off_axis = np.linalg.norm(res.points[:, :2], axis=1)
    assert off_axis.max() < 0.5, off_axis.max()
    assert res.points[:, 2].min() < 1.0 and res.points[:, 2].max() > 199.0
    r_poly = 10 * np.cos(np.pi / 64)  # inscribed radius of the 64-gon
    assert np.all(np.abs(res.radius - r_poly) < 0.1), res.radius
    assert np.allclose(np.diff(arc_length(res.points)), 4.0, atol=0.05)
    assert not AortaScene(v, f).outside(res.points).any()
    # no side branches and equal widths: the message says the rule that fired
    assert "ambiguous" in res.message and "none on the main path" in res.message


def test_torus_section_tube():
    R, r = 40.0, 8.0
    path = arc([0, 0, 0], R, -np.pi / 2, np.pi)  # 270-degree arc, known radius
    v, f = tube(path, r)
    res = extract_centerline(v, f, name="torus", spacing_mm=2.0)
    radial = np.hypot(res.points[:, 0], res.points[:, 2])
    assert np.abs(radial - R).max() < 0.5, np.abs(radial - R).max()
    assert np.abs(res.points[:, 1]).max() < 0.5
    assert arc_length(res.points)[-1] == pytest.approx(1.5 * np.pi * R, abs=2.0)
    assert np.all(np.abs(res.radius - r * np.cos(np.pi / 48)) < 0.15)
    assert centredness((v, f), res, skip_mm=10.0).min() > 0.95


def test_tapered_tube_wider_end_is_valve():
    path = line([0, 0, 0], [0, 0, 150], step=1.0)
    v, f = tube(path, np.linspace(8.0, 12.0, len(path)))
    res = extract_centerline(v, f, name="taper")
    assert res.points[0, 2] < 1 and res.points[-1, 2] > 149  # access at the narrow end
    assert "valve by width" in res.message
    assert res.radius[-1] > res.radius[0] + 3


@pytest.fixture(scope="module")
def branched():
    """Main tube r=10 along z (0..260), a narrower branch r=4 along +x at z=200: the branch
    opening is 60 mm from the top end and 200 mm from the bottom one."""
    main = tube(line([0, 0, 0], [0, 0, 260]), 10.0, n_theta=64)
    branch = tube(line([0, 0, 200], [45, 0, 200]), 4.0, n_theta=32)
    return union(main, branch)


def test_branch_not_in_centerline_and_valve_near_branch(branched):
    v, f = branched
    res = extract_centerline(v, f, name="branched", spacing_mm=2.0)
    assert len(res.ends) == 3
    assert res.points[0, 2] < 1 and res.points[-1, 2] > 259, res.message  # valve at the top
    assert "valve by branches" in res.message and "60 vs" in res.message, res.message
    off = np.linalg.norm(res.points[:, :2], axis=1)
    assert off.max() < 0.5, off.max()  # measured 0.07 mm: the opening barely pulls the axis
    assert res.points[:, 0].max() < 0.5  # never into the branch (x up to 45 mm)
    assert not AortaScene(v, f).outside(res.points).any()
    assert centredness((v, f), res, skip_mm=12.0).min() > 0.8


def test_branch_rule_flips_with_branch_position():
    main = tube(line([0, 0, 0], [0, 0, 260]), 10.0, n_theta=64)
    branch = tube(line([0, 0, 50], [40, 0, 50]), 4.0, n_theta=32)
    v, f = union(main, branch)
    res = extract_centerline(v, f, name="flipped")
    assert res.points[0, 2] > 259 and res.points[-1, 2] < 1  # valve is now the bottom end


def test_caps_given(cylinder):
    v, f = cylinder
    caps = [
        SimpleNamespace(centre=np.array([0, 0, 200.0]), radius=10.0, normal=np.array([0, 0, 1.0])),
        SimpleNamespace(centre=np.array([0, 0, 0.0]), radius=10.0),
    ]  # no normal: estimated
    res = extract_centerline(v, f, name="cyl", caps=caps)
    assert np.linalg.norm(res.points[:, :2], axis=1).max() < 0.5
    assert all(len(e.face_ids) == 64 for e in res.ends)  # the fan caps were found
    assert np.allclose(res.ends[1].normal, [0, 0, -1]) or np.allclose(res.ends[0].normal, [0, 0, -1])


def test_seeded(branched):
    v, f = branched
    res = extract_centerline(v, f, start=[0, 0, 20], end=[40, 0, 200], name="seeded")
    assert res.access_end is None and "seed" in res.message
    assert np.linalg.norm(res.points[0] - [0, 0, 20]) < 1e-6
    assert np.linalg.norm(res.points[-1] - [40, 0, 200]) < 1e-6  # into the branch, as asked
    assert not AortaScene(v, f).outside(res.points).any()
    # a seed just outside the surface snaps to the nearest lumen point
    res2 = extract_centerline(v, f, start=[0, 0, -1.0], end=[0, 0, 150], name="seeded")
    assert res2.points[0, 2] < 1.5


def test_errors(cylinder):
    v, f = cylinder
    with pytest.raises(JaxcathError, match="far|outside the lumen"):
        extract_centerline(v, f, start=[100, 0, 0], end=[0, 0, 100], name="cyl")
    with pytest.raises(JaxcathError, match="both"):
        extract_centerline(v, f, start=[0, 0, 10], name="cyl")
    open_end = f[~np.any(f == len(v) - 1, axis=1)]  # drop the fan cap at z = 200
    with pytest.raises(JaxcathError, match="cyl: .*not closed"):
        extract_centerline(v, open_end, name="cyl")
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    with pytest.raises(JaxcathError, match=r"ball: found 0 flat vessel end.*--start and --end"):
        extract_centerline(ball.vertices, ball.faces, name="ball")
    a = tube(line([0, 0, 0], [0, 0, 50]), 5.0)
    b = tube(line([30, 0, 0], [30, 0, 50]), 5.0)
    two = (np.vstack([a[0], b[0]]), np.vstack([a[1], b[1] + len(a[0])]))
    with pytest.raises(JaxcathError, match="not connected"):
        extract_centerline(*two, start=[0, 0, 25], end=[30, 0, 25], name="two")


def test_find_vessel_ends_rejects_walls():
    # a coarse 12-gon tube: its wall strips are planar but not discs, so only the 2 caps count
    v, f = tube(line([0, 0, 0], [0, 0, 100], step=10), 10.0, n_theta=12)
    ends = find_vessel_ends(v, f)
    assert len(ends) == 2
    assert sorted(round(float(e.centre[2])) for e in ends) == [0, 100]


def test_valve_rule_votes():
    from jaxcath.anatomy.centerline import _choose_valve, arch_apex

    i, why = _choose_valve(10, 12, np.array([60.0]), 200.0, 1)
    assert i == 0 and "branches" in why  # 60 vs 140 mm against the width: a tie goes to the branches
    i, why = _choose_valve(10, 12, np.array([90.0]), 200.0, 1)
    assert i == 1 and "too close to tell" in why and "valve by width" in why  # 90 vs 110 mm
    i, why = _choose_valve(12, 12, np.array([90.0]), 200.0, 1)
    assert i == 0 and "ambiguous" in why and "--start" in why
    i, why = _choose_valve(10, 12, np.zeros(0), 200.0, 0)
    assert i == 1 and "width" in why
    # an arch (a 180 deg turn, radius 30 mm) 40 mm from end 1 of a 300 mm path
    straight = np.column_stack([np.zeros(160), np.zeros(160), np.linspace(0, 159, 160)])
    phi = np.linspace(0, np.pi, 95)[1:]
    arch = np.column_stack([30 - 30 * np.cos(phi), np.zeros_like(phi), 159 + 30 * np.sin(phi)])
    down = np.column_stack([np.full(40, 60.0), np.zeros(40), np.linspace(158, 119, 40)])
    path = np.vstack([straight, arch, down])
    s_apex, angle = arch_apex(path)
    assert angle > np.radians(120) and 200 < s_apex < 230
    # a spurious "branch" (a wall hole) near end 0 is outvoted by the arch and the width
    i, why = _choose_valve(10, 12, np.array([30.0]), 300.0, 1, path=path)
    assert i == 1 and "arch + width" in why and "2 of 3" in why


# --------------------------------------------------------------------------- SynthAorta
@pytest.mark.parametrize("case", [1, 2, 3])
@pytest.mark.slow
def test_synthaorta_vs_skeleton(case):
    if not (SYNTH / "SynthAortaDataset").is_dir():
        pytest.skip(f"SynthAorta data not found at {SYNTH}")
    from jaxcath.anatomy.synthaorta import read_synthaorta

    c = read_synthaorta(SYNTH, case, refinement=8)
    res = extract_centerline(c.vertices, c.faces, name=c.name)
    to_sk = dist_to_polyline(res.points, c.main_path)
    to_cl = dist_to_polyline(c.main_path, res.points)
    assert len(res.ends) == 5  # flat cut faces: 2 main ends + 3 branch tips
    # max < 3 mm also means no detour into a branch (they run 30-50 mm off the main path)
    assert to_sk.mean() < 1.0 and to_sk.max() < 3.0
    assert to_cl.mean() < 1.0 and to_cl.max() < 3.0
    # same access -> valve order as the skeleton
    assert np.linalg.norm(res.points[0] - c.main_path[0]) < 2.0
    assert np.linalg.norm(res.points[-1] - c.main_path[-1]) < 2.0
    assert "valve by branches + arch" in res.message, res.message  # the width is too close to tell
    assert not AortaScene(c.vertices, c.faces).outside(res.points).any()
    assert centredness((c.vertices, c.faces), res, skip_mm=5.0).min() > 0.9  # measured >= 0.94


# --------------------------------------------------------------------------- CathSim phantom
@pytest.mark.slow
def test_cathsim_phantom_with_repair_caps():
    """CT-like phantom (metres, open ends, thick wall) closed by jaxcath.meshes.repair, caps passed in."""
    stl = DATA / "cathsim" / "low_tort.stl"
    if not stl.is_file():
        pytest.skip(f"CathSim phantom not found at {stl}")
    from jaxcath.meshes.repair import load_mesh

    v, f, report, _ = load_mesh(stl)
    res = extract_centerline(v, f, caps=report.caps, name=stl.name)
    # access: the descending aorta cut at y ~ 0; valve: the ascending aorta end (y ~ 43 mm)
    assert res.points[0, 1] < 5.0
    assert 30.0 < res.points[-1, 1] < 60.0 and res.points[-1, 0] < -30.0
    assert 200 < arc_length(res.points)[-1] < 270
    assert not AortaScene(v, f).outside(res.points).any()
    assert centredness((v, f), res, skip_mm=10.0).min() > 0.75
    assert np.all(res.radius > 8.0)  # lumen radius 11-17 mm along the main path, ends included


@pytest.mark.slow
def test_builtin_aorta_matches_its_generating_centre_line():
    """The built-in aorta (445 mm, abdominal -> valve, 94k vertices) is built around a known
    centre line; extraction from its surface alone finds it, in the right order."""
    from scipy.spatial import cKDTree

    from jaxcath.anatomy.builtin import builtin_aorta
    from jaxcath.polyline import resample_polyline

    a = builtin_aorta()
    res = extract_centerline(a.vertices, a.faces, name="builtin")
    to_true = cKDTree(resample_polyline(a.centerline, 0.05)).query(res.points)[0]
    to_ext = cKDTree(resample_polyline(res.points, 0.05)).query(a.centerline)[0]
    assert to_ext.max() < 0.5 and to_ext.mean() < 0.2, (to_ext.mean(), to_ext.max())
    # the tube runs 5 mm past both ends of its centre line; the extraction goes to the caps
    assert np.median(to_true) < 0.2 and to_true.max() < 5.5
    assert np.linalg.norm(res.points[-1] - a.centerline[-1]) < 5.5  # valve end last
    assert "arch" in res.message and "valve by" in res.message
