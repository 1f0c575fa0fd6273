"""Closed lumen surfaces with flat-capped vessel ends, as segmentation tools deliver them (issue 12).

A surface that arrives closed gets no caps from repair; its ends are its planar cut faces, of any
tessellation. Checked on closed tubes whose caps are meshed in five patterns (written through
STL, so in float32), on the three SynthAorta cases written as one closed STL each, on a run
folder's own ``aorta.ply``, and on a branched thick-walled phantom through a whole sweep. The
centre lines must follow the reference within 1 mm mean and 2.5 mm max, stay in the lumen, and
turn by at most 20 degrees between consecutive 4 mm segments, with seeds on or off the axis.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import SMALL_OVERRIDES
from helpers import run_cli
from shapes import branched_wall

from jaxcath.anatomy.centerline import extract_centerline, find_vessel_ends
from jaxcath.anatomy.load import spline_through
from jaxcath.errors import JaxcathError
from jaxcath.meshes.repair import load_mesh
from jaxcath.meshes.scene import AortaScene
from jaxcath.polyline import arc_length, distance_to_polyline, turn_angles

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SYNTH = DATA / "synthaorta"
needs_synth = pytest.mark.skipif(
    not (SYNTH / "SynthAortaDataset").is_dir(), reason=f"SynthAorta data not found at {SYNTH}"
)


# --------------------------------------------------------------------------- cap patterns
def _disc(rim: np.ndarray, pattern: str, rng) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of a flat disc (2-D, radius 1) bounded by the ``rim`` (n, 2) polygon, in one of
    the patterns caps come in. Returns the extra interior points (k, 2) and triangles indexing
    rim points first (0..n-1), then the interior points."""
    from scipy.spatial import Delaunay

    n = len(rim)
    if pattern == "fan":
        inner = np.zeros((1, 2))
        tri = np.column_stack([np.full(n, n), np.arange(n), (np.arange(n) + 1) % n])
        return inner, tri
    if pattern == "ear":  # long slivers from one rim vertex, as ear clipping makes them
        tri = np.column_stack([np.zeros(n - 2, int), np.arange(1, n - 1), np.arange(2, n)])
        return np.zeros((0, 2)), tri
    if pattern == "rings":  # concentric rings, as a paving mesher makes them
        radii = np.linspace(0.8, 0.2, 4)
        inner = np.vstack([r * rim for r in radii] + [np.zeros((1, 2))])
    elif pattern == "grid":  # a fine grid clipped to the disc (the SynthAorta caps' pattern)
        g = np.linspace(-1, 1, 33)
        x, y = (a.ravel() for a in np.meshgrid(g, g))
        inner = np.column_stack([x, y])[np.hypot(x, y) < 0.95]
    else:  # "random": an unstructured remesh
        p = rng.uniform(-1, 1, (600, 2))
        inner = p[np.hypot(*p.T) < 0.93]
    pts = np.vstack([rim, inner])
    tri = Delaunay(pts).simplices
    return inner, tri


def capped_tube(pattern: str, length=150.0, radius=11.0, n_theta=96, oblique_deg=0.0, seed=0):
    """A closed straight tube along z with flat caps in ``pattern``; the top cap cut at
    ``oblique_deg`` (its plane tilted about y). Vertices (V, 3) mm, faces (F, 3), outward."""
    rng = np.random.default_rng(seed)
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    rim = np.column_stack([np.cos(th), np.sin(th)])
    z = np.linspace(0.0, length, int(length / 2.0) + 1)
    tilt = np.tan(np.radians(oblique_deg))
    rings = []
    for k, zk in enumerate(z):
        zz = np.full(n_theta, zk) + (k / (len(z) - 1)) * tilt * radius * rim[:, 0]
        rings.append(np.column_stack([radius * rim, zz]))
    v = np.vstack(rings)
    ids = np.arange(len(z) * n_theta).reshape(len(z), n_theta)
    a, b = ids[:-1], np.roll(ids[:-1], -1, axis=1)
    c, d = np.roll(ids[1:], -1, axis=1), ids[1:]
    faces = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    for k, top in ((0, False), (len(z) - 1, True)):
        inner, tri = _disc(rim, pattern, rng)
        zin = z[k] + (tilt * radius * inner[:, 0] if top else np.zeros(len(inner)))
        base = len(v)
        v = np.vstack([v, np.column_stack([radius * inner, zin])])
        rim_ids = ids[k]
        lookup = np.concatenate([rim_ids, base + np.arange(len(inner))])
        t = lookup[tri]
        faces.append(t if top else t[:, ::-1])
    f = np.concatenate(faces)
    # orient every cap triangle outward (Delaunay's winding is arbitrary)
    p = v[f]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    cen = p.mean(1)
    out = np.where(cen[:, 2] > length / 2, 1.0, -1.0)
    cap = np.abs(nrm[:, 2]) > 0.5 * np.linalg.norm(nrm, axis=1)
    flip = cap & (nrm[:, 2] * out < 0)
    f[flip] = f[flip][:, ::-1]
    return v, f


@pytest.mark.parametrize("pattern", ["grid", "fan", "ear", "rings", "random"])
def test_flat_caps_of_any_tessellation_are_found(tmp_path, pattern):
    v, f = capped_tube(pattern, oblique_deg=25.0 if pattern in ("grid", "random") else 0.0)
    path = tmp_path / f"tube-{pattern}.stl"
    trimesh.Trimesh(v, f, process=False).export(path)  # float32 coordinates, a triangle soup
    rv, rf, rep = load_mesh(path)[:3]
    assert not rep.caps  # it arrives closed: repair adds nothing
    ends = find_vessel_ends(rv, rf)
    assert len(ends) == 2, [e.radius for e in ends]
    res = extract_centerline(rv, rf, caps=rep.caps, name=path.name, spacing_mm=2.0)
    assert np.hypot(*res.points[:, :2].T).max() < 0.5
    assert res.points[:, 2].min() < 1.0 and res.points[:, 2].max() > 145.0
    assert turn_angles(res.points).max() < 20.0


def test_a_closed_surface_without_flat_ends_names_seed_points():
    ball = trimesh.creation.capsule(height=120.0, radius=10.0, count=[32, 32])
    with pytest.raises(JaxcathError) as err:
        extract_centerline(ball.vertices, ball.faces, name="capsule")
    msg = str(err.value)
    assert "found 0 flat vessel end" in msg and "--start" in msg and "--end" in msg
    # the suggested seeds are the capsule's two far ends (its axis is z, 120 mm between centres)
    nums = [float(x) for x in msg.rsplit("--start", 1)[1].replace("--end", " ").split("(")[0].split()]
    a, b = np.array(nums[:3]), np.array(nums[3:6])
    assert abs(a[2] - b[2]) > 120.0 and np.hypot(*a[:2]) < 6 and np.hypot(*b[:2]) < 6  # voxel points near the tips


@pytest.mark.slow
def test_a_run_folders_own_aorta_ply(tmp_path):
    """jaxcath's own closed aorta.ply (the built-in aorta, flat-ended) reads back automatically."""
    from jaxcath.anatomy.builtin import builtin_aorta

    a = builtin_aorta()
    ply = tmp_path / "aorta.ply"
    trimesh.Trimesh(a.vertices, a.faces, process=False).export(ply)
    out = tmp_path / "cl.csv"
    rc, stdout, err = run_cli(["centerline", str(ply), "-o", str(out)])
    assert rc == 0, err
    p = np.loadtxt(out, delimiter=",", skiprows=1)
    assert distance_to_polyline(p, a.centerline).mean() < 1.0
    assert np.linalg.norm(p[-1] - a.centerline[-1]) < 5.0  # the same valve end
    assert turn_angles(p).max() < 20.0


# --------------------------------------------------------------------------- SynthAorta as closed STL
def _synth_stl(tmp_path, case):
    from jaxcath.anatomy.synthaorta import read_synthaorta

    c = read_synthaorta(SYNTH, case, refinement=8)
    stl = tmp_path / f"synthaorta-{case}.stl"
    trimesh.Trimesh(c.vertices, c.faces, process=False).export(stl)
    return stl, spline_through(c.main_path)


def _off_axis(sk, end: int, mm: float) -> np.ndarray:
    t = sk[1] - sk[0] if end == 0 else sk[-1] - sk[-2]
    n = np.cross(t, [0.0, 0.0, 1.0])
    return sk[0 if end == 0 else -1] + mm * n / np.linalg.norm(n)


@needs_synth
@pytest.mark.parametrize("case", [1, 2, 3])
@pytest.mark.slow
def test_synthaorta_as_closed_stl(tmp_path, case):
    stl, sk = _synth_stl(tmp_path, case)
    v, f, rep, _ = load_mesh(stl)
    scene = AortaScene(v, f)
    seeds = {
        "automatic": {},
        "seeds on the axis": dict(start=sk[0], end=sk[-1]),
        "seeds 5 mm off the axis": dict(start=_off_axis(sk, 0, 5.0), end=_off_axis(sk, -1, 5.0)),
    }
    for how, kw in seeds.items():
        res = extract_centerline(v, f, caps=rep.caps, name=stl.name, **kw)
        d = distance_to_polyline(res.points, sk)
        assert d.mean() < 1.0 and d.max() < 2.5, (how, d.mean(), d.max())  # measured 0.61-0.68, 2.0-2.4
        assert turn_angles(res.points).max() < 20.0, how  # measured 12-14
        assert not scene.outside(res.points).any(), how
        assert np.linalg.norm(res.points[0] - sk[0]) < 3.0, how  # access end first
        assert np.linalg.norm(res.points[-1] - sk[-1]) < 3.0, how
        # the skeleton's spline through nodes 14 mm apart is 2% longer (measured 6-7 mm)
        assert abs(arc_length(res.points)[-1] / arc_length(sk)[-1] - 1.0) < 0.03, how


# --------------------------------------------------------------------------- a branched phantom, swept
@pytest.mark.slow
def test_branched_thick_walled_phantom_sweeps(tmp_path):
    (v, f), _, _ = branched_wall()
    stl = tmp_path / "branched.stl"
    trimesh.Trimesh(v, f, process=False).export(stl)
    root = tmp_path / "outputs"
    rc, stdout, err = run_cli(
        [
            "sweep",
            *SMALL_OVERRIDES,
            f"aorta.mesh={stl}",
            f"output.root={root}",
            "output.run_id=b",
            "output.figures=false",
        ]
    )
    assert rc in (0, 3), err
    man = json.loads((root / "b" / "manifest.json").read_text())
    notes = " ".join(man["aorta_notes"])
    assert "kept the lumen of a thick-walled model" in notes and "capped 3 open ends" in notes
    assert "the two widest of 3 ends" in notes
    cl = np.loadtxt(root / "b" / "aorta_centerline.csv", delimiter=",", skiprows=1)
    assert np.hypot(*cl[:, :2].T).max() < 1.0  # the main vessel, not the branch
    assert cl[-1, 2] > 150.0  # valve end: the end nearer the branch (60 vs 100 mm)
    assert man["status_counts"]["non_finite"] == 0
