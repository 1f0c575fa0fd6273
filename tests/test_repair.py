"""Repair, validation and loading of aorta surfaces (jaxcath.meshes.repair), on closed-form meshes.

The tube is a regular 64-gon prism of circumradius R = 10 mm and length L = 120 mm along z,
open at both ends: capped, it encloses the prism volume A L with A = (n/2) R^2 sin(2 pi/n),
and each cap has the equivalent radius sqrt(A / pi) ~ 0.998 R.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from malformed_corpus import _tube, write_corpus

from jaxcath.errors import JaxcathError
from jaxcath.meshes.repair import Cap, RepairReport, load_mesh, repair_mesh, validate_mesh
from jaxcath.meshes.scene import AortaScene, check_watertight

R, L, N = 10.0, 120.0, 64
POLY_AREA = 0.5 * N * R * R * math.sin(2 * math.pi / N)
CATHSIM = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cathsim" / "low_tort.stl"


def closed_ok(v, f):
    """Watertight, consistently wound, outward; returns the enclosed volume (mm^3)."""
    check_watertight(v, f, "test")
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 0
    return m.volume


@pytest.fixture(scope="module")
def tube():
    return _tube(radius=R, length=L, rings=25, sections=N)


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_open_tube_gets_two_caps(tube):
    v, f = tube
    rv, rf, rep = repair_mesh(v, f, "tube.stl")
    assert isinstance(rep, RepairReport) and len(rep.caps) == 2
    assert all(isinstance(c, Cap) for c in rep.caps)
    vol = closed_ok(rv, rf)
    assert vol == pytest.approx(POLY_AREA * L, rel=1e-9)
    by_z = sorted(rep.caps, key=lambda c: c.centre[2])
    for cap, z, nz in zip(by_z, (0.0, L), (-1.0, 1.0)):
        np.testing.assert_allclose(cap.centre, [0.0, 0.0, z], atol=1e-9)
        np.testing.assert_allclose(cap.normal, [0.0, 0.0, nz], atol=1e-9)
        assert cap.radius == pytest.approx(math.sqrt(POLY_AREA / math.pi), rel=1e-9)
        assert cap.n_boundary == N
    assert not rep.inverted and rep.flipped_faces == 0 and rep.merged_vertices == 0
    assert rep.summary() == "capped 2 open ends (radius 10.0 mm)"
    scene = AortaScene(rv, rf)
    axis = np.column_stack([np.zeros(5), np.zeros(5), np.linspace(1.0, L - 1.0, 5)])
    assert not scene.outside(axis).any()
    assert scene.outside(np.array([[0.0, 0.0, L + 5.0], [0.0, 0.0, -5.0], [30.0, 0.0, 60.0]])).all()


def test_repair_is_idempotent_on_a_closed_mesh(sphere):
    v, f = sphere
    rv, rf, rep = repair_mesh(v, f)
    assert rep.summary() == "no repair needed" and rep.caps == ()
    np.testing.assert_array_equal(rf, f)
    np.testing.assert_array_equal(rv, v)


def test_soup_is_merged(sphere):
    v, f = sphere
    soup = v[f].reshape(-1, 3) + np.random.default_rng(0).normal(0, 1e-9, (3 * len(f), 3))
    rv, rf, rep = repair_mesh(soup, np.arange(3 * len(f)).reshape(-1, 3))
    assert len(rv) == len(v) and rep.merged_vertices == 3 * len(f) - len(v)
    assert closed_ok(rv, rf) == pytest.approx(trimesh.Trimesh(v, f).volume, rel=1e-9)
    assert rep.summary() == f"merged {3 * len(f) - len(v)} duplicate vertices"


def test_flipped_faces_rewound(sphere):
    v, f = sphere
    bad = f.copy()
    idx = np.arange(0, len(f), 37)
    bad[idx] = bad[idx][:, ::-1]
    rv, rf, rep = repair_mesh(v, bad)
    assert rep.flipped_faces == len(idx) and not rep.inverted
    np.testing.assert_array_equal(rf, f)
    closed_ok(rv, rf)


def test_inside_out_mesh_inverted(sphere, tube):
    v, f = sphere
    rv, rf, rep = repair_mesh(v, f[:, ::-1])
    assert rep.inverted and rep.flipped_faces == 0
    np.testing.assert_array_equal(rf, f)
    assert "turned the surface inside out" in rep.summary()
    tv, tf = tube
    rv, rf, rep = repair_mesh(tv, tf[:, ::-1])  # an open tube wound inward
    assert rep.inverted and len(rep.caps) == 2
    assert closed_ok(rv, rf) == pytest.approx(POLY_AREA * L, rel=1e-9)


def test_degenerate_duplicate_unreferenced_and_specks(tube):
    v, f = tube
    rings = v.reshape(25, N, 3)
    ids = np.arange(25 * N).reshape(25, N)
    speck = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    extra_v = np.concatenate([v, 500.0 + np.arange(30.0).reshape(10, 3), speck.vertices + [0.0, 50.0, 60.0]])
    degenerate = np.array(
        [
            [0, 0, 5],
            [7, 8, 8],  # repeated corner
            [ids[0, 3], ids[1, 3], ids[2, 3]],
        ]
    )  # collinear, zero area
    duplicate = np.concatenate([f[:5], f[10:12][:, ::-1]])
    faces = np.concatenate([f, degenerate, duplicate, speck.faces + len(v) + 10])
    assert np.allclose(rings[0, 3, :2], rings[2, 3, :2])
    rv, rf, rep = repair_mesh(extra_v, faces, "messy.stl")
    assert rep.degenerate_faces == 3 and rep.duplicate_faces == 7
    assert rep.unreferenced_vertices == 10 and rep.small_components_removed == 1
    assert len(rep.caps) == 2
    assert closed_ok(rv, rf) == pytest.approx(POLY_AREA * L, rel=1e-9)
    s = rep.summary()
    for part in (
        "dropped 3 degenerate faces",
        "dropped 7 duplicate faces",
        "removed 1 small disconnected pieces",
        "removed 10 unreferenced vertices",
        "capped 2 open ends",
    ):
        assert part in s
    assert "\n" not in s


def test_nonmanifold_fin_dropped(sphere):
    v, f = sphere
    a, b = f[0, 0], f[0, 1]
    fin_tip = (v[a] + v[b]) / 2 + 5.0 * (v[a] + v[b]) / np.linalg.norm(v[a] + v[b])
    rv, rf, rep = repair_mesh(np.concatenate([v, [fin_tip]]), np.concatenate([f, [[a, b, len(v)]]]))
    assert rep.nonmanifold_faces_removed == 1 and rep.caps == ()
    assert len(rf) == len(f)
    closed_ok(rv, rf)


def sheared_tube(shift):
    """Open tube whose rings slide sideways by ``shift`` (1 - z/L): an oblique prism of the
    same cross-section, so the same volume."""
    v, f = _tube(radius=R, length=L, rings=13, sections=N)
    v = v.copy()
    v[:, 0] += shift * (1 - v[:, 2] / L)
    return v, f


def test_pinched_loops_are_capped():
    """Two open tubes touching at one vertex of their top rings (a pinch where two boundary
    loops share a vertex)."""
    va, fa = _tube(radius=R, length=L, rings=13, sections=N)
    vb, fb = sheared_tube(6.0)
    vb = vb + [2 * R, 0.0, 0.0]
    vb = np.roll(vb.reshape(13, N, 3), N // 2, axis=1).reshape(-1, 3)  # vertex 0 at angle pi
    top_a = 12 * N  # (R, 0, L)
    top_b = 12 * N  # (2R - R, 0, L): the same point
    np.testing.assert_allclose(va[top_a], vb[top_b], atol=1e-12)
    rv, rf, rep = repair_mesh(np.concatenate([va, vb]), np.concatenate([fa, fb + len(va)]))
    assert rep.merged_vertices == 1 and len(rep.caps) == 4
    assert closed_ok(rv, rf) == pytest.approx(2 * POLY_AREA * L, rel=1e-9)


def thick_tube(r_in, r_out, length, rims=(True, True), rings=21, sections=48):
    """Closed-form thick-walled tube (a vessel modelled with its wall): outer and inner
    surfaces wound away from the material, joined by flat annular rims at the chosen ends."""
    z = np.linspace(0.0, length, rings)
    phi = 2 * np.pi * np.arange(sections) / sections
    ring = lambda r: np.column_stack(
        [
            np.tile(r * np.cos(phi), rings),  # noqa: E731
            np.tile(r * np.sin(phi), rings),
            np.repeat(z, sections),
        ]
    )
    v = np.concatenate([ring(r_out), ring(r_in)])
    ids = np.arange(rings * sections).reshape(rings, sections)
    a, b = ids[:-1], np.roll(ids[:-1], -1, axis=1)
    c, d = np.roll(ids[1:], -1, axis=1), ids[1:]
    outer = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    inner = outer[:, ::-1] + rings * sections
    faces = [outer, inner]
    for end, k in ((0, 0), (1, rings - 1)):
        if not rims[end]:
            continue
        o, i = ids[k], ids[k] + rings * sections
        o2, i2 = np.roll(o, -1), np.roll(i, -1)
        rim = np.concatenate([np.stack([o, i, i2], 1), np.stack([o, i2, o2], 1)])
        faces.append(rim if end == 0 else rim[:, ::-1])
    return v, np.concatenate(faces)


@pytest.mark.parametrize("rims", [(True, True), (True, False)])
def test_thick_walled_model_reduced_to_lumen(rims):
    r_in, r_out = 10.0, 12.0
    v, f = thick_tube(r_in, r_out, 150.0, rims)
    assert trimesh.Trimesh(v, f, process=False).is_winding_consistent
    rv, rf, rep = repair_mesh(v, f, "phantom.stl")
    area = 0.5 * 48 * r_in**2 * math.sin(2 * math.pi / 48)
    assert closed_ok(rv, rf) == pytest.approx(area * 150.0, rel=1e-6)
    assert len(rep.caps) == 2 and rep.wall_faces_removed == len(f) - 2 * 20 * 48
    for c in rep.caps:
        assert c.radius == pytest.approx(math.sqrt(area / math.pi), rel=1e-6)
    assert "kept the lumen of a thick-walled model" in rep.summary()
    scene = AortaScene(rv, rf)
    assert not scene.outside(np.array([[0.0, 0.0, 75.0], [0.0, 8.0, 10.0]])).any()
    assert scene.outside(np.array([[0.0, 11.0, 75.0], [0.0, 0.0, 160.0]])).all()


def test_torus_is_not_taken_for_a_wall():
    """Euler characteristic 0 like a wall model, but a solid lumen: kept whole."""
    m = trimesh.creation.torus(major_radius=40.0, minor_radius=10.0, major_sections=64, minor_sections=24)
    rv, rf, rep = repair_mesh(m.vertices, m.faces)
    assert rep.wall_faces_removed == 0 and len(rf) == len(m.faces)


def test_validate_mesh_errors(sphere):
    v, f = sphere
    cases = [
        (v, np.zeros((0, 3), int), "a point cloud"),
        (v, np.concatenate([f, [[0, 1, len(v)]]]), "face indices out of range"),
        (np.where(np.arange(len(v))[:, None] == 3, np.nan, v), f, "NaN or infinite"),
        (v, f[:50], "only 50 faces"),
    ]
    for vv, ff, expected in cases:
        with pytest.raises(JaxcathError) as ei:
            validate_mesh(vv, ff, "seg.vtp")
        msg = str(ei.value)
        assert msg.startswith("seg.vtp: ") and expected in msg and "\n" not in msg
    validate_mesh(v, f, "seg.vtp")


def test_cannot_close_is_a_one_line_error():
    """A Moebius strip cannot be wound consistently."""
    n = 60
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    w = np.array([-1.0, 1.0])
    v = np.stack(
        [
            (40 + 5 * w[None, :] * np.cos(s[:, None] / 2)) * np.cos(s[:, None]),
            (40 + 5 * w[None, :] * np.cos(s[:, None] / 2)) * np.sin(s[:, None]),
            np.broadcast_to(5 * w[None, :] * np.sin(s[:, None] / 2), (n, 2)),
        ],
        -1,
    ).reshape(-1, 3)
    i = np.arange(n)
    j = (i + 1) % n
    a, b = 2 * i, 2 * i + 1
    c = np.where(j == 0, 1, 2 * j)  # the half twist swaps the two edges at the seam
    d = np.where(j == 0, 0, 2 * j + 1)
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    with pytest.raises(JaxcathError) as ei:
        repair_mesh(v, f, "strip.obj")
    msg = str(ei.value)
    assert msg.startswith("strip.obj: ") and "non-orientable" in msg and "\n" not in msg


def test_load_mesh_units_and_formats(tmp_path, tube):
    v, f = tube
    trimesh.Trimesh(v / 1000, f, process=False).export(tmp_path / "tube_m.stl")
    rv, rf, rep, msg = load_mesh(tmp_path / "tube_m.stl")
    assert "taken as metres, scaled x1000 to mm" in msg and msg.startswith("tube_m.stl: ")
    assert closed_ok(rv, rf) == pytest.approx(POLY_AREA * L, rel=1e-5)
    assert len(rep.caps) == 2 and rep.merged_vertices > 0
    with pytest.raises(JaxcathError, match="with aorta.units=mm"):
        load_mesh(tmp_path / "tube_m.stl", units="mm")


@pytest.mark.slow
def test_load_mesh_100k_vertices(tmp_path):
    """An STL soup of a 100k-vertex open tube: merged, capped and checked."""
    v, f = _tube(radius=R, length=300.0, rings=400, sections=250)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "big.stl")
    rv, rf, rep, _ = load_mesh(tmp_path / "big.stl")
    assert len(rv) == len(v) + 2  # a centre vertex per fan cap
    assert len(rep.caps) == 2
    closed_ok(rv, rf)


def test_mesh_corpus_rejected(tmp_path):
    cases = [c for c in write_corpus(tmp_path) if c[2] == "mesh"]
    assert len(cases) >= 30
    problems = []
    for path, expected, _ in cases:
        try:
            load_mesh(path)
            problems.append(f"{path.name}: accepted")
        except JaxcathError as exc:
            msg = str(exc)
            if "\n" in msg or path.name not in msg or expected not in msg:
                problems.append(f"{path.name}: {msg!r} (expected {expected!r})")
    assert not problems, problems


@pytest.mark.skipif(not CATHSIM.exists(), reason=f"{CATHSIM} is absent (shared anatomy data)")
def test_cathsim_phantom_loads_closed():
    """CathSim's low_tort.stl: a thick-walled phantom in metres, open at its inlet (with a
    flange glued on by non-manifold edges) and rimmed at the other ends."""
    v, f, rep, msg = load_mesh(CATHSIM)
    assert "taken as metres" in msg
    assert closed_ok(v, f) > 1e5  # mm^3: the lumen, ~1.6e5, not the ~5e4 of wall material
    assert len(rep.caps) >= 2 and rep.wall_faces_removed > 0 and rep.nonmanifold_faces_removed > 0
    radii = sorted(c.radius for c in rep.caps)
    assert 2.0 < radii[0] and radii[-1] < 20.0
    scene = AortaScene(v, f)
    inside = np.array([c.centre - 2.0 * c.normal for c in rep.caps])
    assert not scene.outside(inside).any()
    assert scene.outside(np.array([[1000.0, 1000.0, 1000.0]])).all()


def test_equal_disconnected_pieces_warned_and_kept_one_named(tube):
    """Two equal tubes: one is dropped, not as a 'small' piece; a warning names the kept one."""
    v, f = tube
    both_v, both_f = np.vstack([v, v + [40.0, 0.0, 0.0]]), np.vstack([f, f + len(v)])
    v2, f2, rep = repair_mesh(both_v, both_f, "two.stl")
    assert abs(v2[:, 0].mean()) < 1.0  # the first in the file is kept
    assert "small" not in rep.summary() and "removed 1 large disconnected piece" in rep.summary()
    (line,) = rep.warnings("two.stl")
    assert line.startswith("warning: two.stl: 2 disconnected pieces of equal size")
    assert "kept the first in the file, around (-0.0, -0.0, 60.0) mm" in line and "(40.0, -0.0, 60.0)" in line
    # a speck is still just small, and no warning
    speck = np.vstack([v, v[:3] * 0.01 + [0.0, 50.0, 0.0]]), np.vstack([f, [[len(v), len(v) + 1, len(v) + 2]]])
    _, _, rep = repair_mesh(*speck, "speck.stl")
    assert "removed 1 small disconnected pieces" in rep.summary() and rep.warnings("speck.stl") == ()


def test_self_intersecting_tube_warned(tube):
    """A U-tube whose legs (10 mm radius, axes 12 mm apart) pass through each other is one
    connected, closable surface: accepted, with one warning line; a clean tube gets none."""
    from shapes import _ring_strip, _sweep_rings

    r, half, leg, sections = 10.0, 6.0, 80.0, 48
    z = np.linspace(0.0, leg, 41)
    a = np.linspace(np.pi, 0.0, 12)[1:-1]
    path = np.vstack(
        [
            np.column_stack([-half + 0 * z, 0 * z, z]),
            np.column_stack([half * np.cos(a), 0 * a, leg + half * np.sin(a)]),
            np.column_stack([half + 0 * z, 0 * z, z[::-1]]),
        ]
    )
    n_in = np.vstack(
        [
            np.tile([1.0, 0, 0], (len(z), 1)),
            -np.column_stack([np.cos(a), 0 * a, np.sin(a)]),
            np.tile([-1.0, 0, 0], (len(z), 1)),
        ]
    )
    v = _sweep_rings(path, n_in, r, sections)
    _, _, rep = repair_mesh(v, _ring_strip(len(path), sections), "crossed.stl")
    warn = [w for w in rep.warnings("crossed.stl") if "intersects itself" in w]
    assert len(warn) == 1 and rep.crossing_edges > 10
    assert warn[0].startswith("warning: crossed.stl: the surface intersects itself (")
    _, _, clean = repair_mesh(*tube, "tube.stl")
    assert clean.crossing_edges == 0 and clean.warnings("tube.stl") == ()


def test_repair_warnings_are_anatomy_notes(tmp_path, tube):
    """The warning is one line of the anatomy's notes (printed, and the manifest's aorta_notes)."""
    from jaxcath.anatomy.load import load_surface

    v, f = tube
    path = tmp_path / "two.stl"
    trimesh.Trimesh(np.vstack([v, v + [40.0, 0.0, 0.0]]), np.vstack([f, f + len(v)]), process=False).export(path)
    notes = load_surface(str(path), "mm").notes
    assert sum(n.startswith("warning: two.stl: 2 disconnected pieces of equal size") for n in notes) == 1


def test_load_estimate_announces_large_stl_only(tmp_path, tube, monkeypatch):
    """A binary STL's face count comes from its header; small meshes get no line."""
    from jaxcath.anatomy import load

    path = tmp_path / "t.stl"
    trimesh.Trimesh(*tube, process=False).export(path)
    assert load.load_estimate(str(path)) is None and load.load_estimate("builtin") is None
    monkeypatch.setattr(load, "_ANNOUNCE_S", 0.0)
    n = len(tube[1])
    secs = load.LOAD_S_FIXED + load.LOAD_S_PER_FACE * n
    expected = f"loading t.stl: {n:,} faces, about {secs:.0f} s (reading, repair, centre line)"
    assert load.load_estimate(str(path)) == expected
