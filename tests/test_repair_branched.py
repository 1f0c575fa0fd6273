"""Repair of branched thick-walled phantoms and surfaces that touch themselves (issue 12).

The models are the class of CathSim's phantoms: a vessel modelled with its wall, a side branch
leaving at an oblique angle, connector stubs glued onto the rims and fins at the junction; and
vessels whose walls touch along a line, which leaves edges with four faces. Each has a known
lumen volume. Built in ``tests/shapes.py`` (marching tetrahedra on an implicit model, or swept
polygons).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from shapes import branched_wall, fin, rim_loop_sleeve, u_tube

from jaxcath.meshes.nonmanifold import split_nonmanifold
from jaxcath.meshes.repair import repair_mesh
from jaxcath.meshes.scene import AortaScene
from jaxcath.meshes.topology import drop_degenerate, drop_duplicates, edge_table, merge_vertices


def _volume(v, f) -> float:
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent
    return float(m.volume)


def _nonmanifold(v, f) -> int:
    return int((edge_table(f, len(v)).count > 2).sum())


def _cleaned(v, f):
    """Repair's steps 1-2: coincident vertices merged, degenerate and duplicate faces dropped (the
    U's bend collapses to a point on its inner side, which leaves slivers there)."""
    v, f, _ = merge_vertices(v, f, 1e-9)
    f, _ = drop_degenerate(v, f, 1e-18)
    return v, drop_duplicates(f)[0]


@pytest.fixture(scope="module")
def phantom():
    (v, f), volume, tip = branched_wall()
    return v, f, volume, tip


@pytest.mark.slow
def test_branched_thick_walled_phantom(phantom):
    v, f, volume, tip = phantom
    rv, rf, rep = repair_mesh(v, f, "phantom.stl")
    assert _volume(rv, rf) == pytest.approx(volume, rel=0.005)  # measured 0.998
    assert len(rep.caps) == 3 and rep.wall_faces_removed > 0
    assert sorted(round(c.radius) for c in rep.caps) == [5, 12, 12]
    scene = AortaScene(rv, rf)
    inside = np.array([[0, 0, 50.0], [0, 0, 150.0], tip - 3.0 * (tip - [0, 0, 100.0]) / 45.0])
    assert not scene.outside(inside).any()
    assert scene.outside(np.array([[0, 11.0, 50.0], [0, 0, 165.0]])).all()  # in the wall, beyond the end


@pytest.mark.slow
def test_phantom_with_stubs_and_a_fin(phantom):
    """Connector stubs glued onto both main rims and a fin at the branch junction put a third face on
    hundreds of edges; they are cut loose and dropped, and the lumen is the same."""
    v, f, volume, _ = phantom
    v, f, _ = merge_vertices(v, f, 1e-9)
    parts_v, parts_f = [v], [f]
    n = len(v)
    for z0, depth in ((0.0, 8.0), (160.0, -8.0)):
        sv, sf = rim_loop_sleeve(v, f, z0, r_min=11.0, depth=depth)
        parts_v.append(sv)
        parts_f.append(np.where(sf >= len(v), sf - len(v) + n, sf))
        n += len(sv)
    fv, ff = fin(v, f, near=np.array([12.0, 0.0, 100.0 + 12.0 / np.tan(np.radians(60.0))]))
    parts_v.append(fv)
    parts_f.append(np.where(ff >= len(v), ff - len(v) + n, ff))
    V, F = np.concatenate(parts_v), np.concatenate(parts_f)
    assert _nonmanifold(V, F) > 200
    rv, rf, rep = repair_mesh(V, F, "phantom+stubs.stl")
    assert _volume(rv, rf) == pytest.approx(volume, rel=0.005)
    assert len(rep.caps) == 3
    # stubs and the fin are sheets of their own: dropped whole, said on the one line
    assert rep.nonmanifold_faces_removed == len(F) - len(f) and "faces at non-manifold edges" in rep.summary()


def test_lumen_touching_itself_is_split_not_refused():
    """A U-shaped lumen whose legs touch along a line: 40 edges with four faces, all in one sheet, so
    keeping sheets largest first cannot help (this stopped repair before). Pairing the faces across
    the open side splits them; nothing is dropped."""
    v, f, volume = u_tube()
    assert _nonmanifold(*_cleaned(v, f)) == 40
    rv, rf, rep = repair_mesh(v, f, "u.stl")
    assert rep.nonmanifold_edges_split == 40 and rep.nonmanifold_faces_removed == 0
    assert _volume(rv, rf) == pytest.approx(volume, rel=2e-3)  # the bend's inner edge collapses
    assert not rep.caps


def test_thick_walled_u_tube_touching_outside():
    v, f, volume = u_tube(wall=2.0)
    rv, rf, rep = repair_mesh(v, f, "u-wall.stl")
    assert rep.wall_faces_removed > 0 and len(rep.caps) == 2
    assert _volume(rv, rf) == pytest.approx(volume, rel=2e-3)


def test_split_pairs_across_the_open_side():
    """Brute force on the U: after the split no edge has more than two faces, the face list is the
    same (re-indexed), and every new vertex coincides with an old one."""
    v, f = _cleaned(*u_tube()[:2])
    sv, sf, n = split_nonmanifold(v, f)
    assert n == 40 and len(sf) == len(f) and len(sv) > len(v)
    assert _nonmanifold(sv, sf) == 0
    np.testing.assert_array_equal(sv[sf], v[f])  # same triangles, same corners in space
    m = trimesh.Trimesh(sv, sf, process=False)
    assert m.is_winding_consistent and m.is_watertight
    # the contact line's vertices split in two (40 copies for its 41 vertices: at the leg ends the
    # caps' fans still join the faces round the vertex); nothing else is touched
    assert len(sv) - len(v) == 40


def test_a_surface_without_nonmanifold_edges_is_unchanged():
    v, f, _ = u_tube(wall=2.0)  # the outer walls touch, but no edge is shared once split
    v, f = _cleaned(v, f)
    sv, sf, n = split_nonmanifold(v, f)
    again = split_nonmanifold(sv, sf)
    assert n > 0 and again[2] == 0 and again[0] is sv and again[1] is sf
