"""SynthAorta reader: spec parsing, binary-file checks, surface and skeleton of the 3 cases.

Found on the released data (cases 1-3): the main aorta is skeleton nodes 4 -> 21 (one-based)
in every case, 22 nodes, 294/309/298 mm; it is both the leaf pair with the largest mean
radius and the longest leaf-to-leaf path. Node 4 is the descending-thoracic end (lowest z)
and node 21 the root: 60/66/62 mm from the nearest branch junction vs 204/211/206 mm.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from jaxcath.errors import JaxcathError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SYNTH = DATA / "synthaorta"
DS = SYNTH / "SynthAortaDataset"

pytestmark = pytest.mark.skipif(not DS.is_dir(), reason=f"SynthAorta data not found at {DS}")


def _fake_dataset(tmp_path: Path) -> Path:
    """A dataset folder of symbolic links to the real files (so single files can be replaced)."""
    out = tmp_path / "SynthAortaDataset"
    for sub in ("MeshNodes", "SkeletonData", "ConnectivityMatrices"):
        (out / sub).mkdir(parents=True)
        for f in (DS / sub).iterdir():
            os.symlink(f, out / sub / f.name)
    return out


def _replace(path: Path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


# --------------------------------------------------------------------------- spec
def test_parse_spec_forms():
    from jaxcath.anatomy.synthaorta import parse_spec

    assert parse_spec(f"synthaorta:{DS}#2") == (DS, 2)
    assert parse_spec(f"synthaorta:{SYNTH}#1") == (DS, 1)  # the parent folder works too


@pytest.mark.parametrize(
    "spec, match",
    [
        ("synthaorta:{S}", "missing the case number"),
        ("synthaorta:{S}#x", "not an integer"),
        ("synthaorta:{S}#7", "available cases: 1, 2, 3"),
        ("synthaorta:/no/such/folder#1", "does not exist"),
        ("synthaorta:{S}/SynthAortaDataset/MeshNodes#1", "not a SynthAorta dataset folder"),
        ("stl:{S}#1", "synthaorta:PATH#N"),
    ],
)
def test_parse_spec_errors(spec, match):
    from jaxcath.anatomy.synthaorta import parse_spec

    with pytest.raises(JaxcathError, match=match) as e:
        parse_spec(spec.format(S=SYNTH))
    assert "\n" not in str(e.value)


# --------------------------------------------------------------------------- reader
@pytest.fixture(scope="module")
def cases():
    from jaxcath.anatomy.synthaorta import read_synthaorta

    return {n: read_synthaorta(SYNTH, n) for n in (1, 2, 3)}


@pytest.mark.parametrize("n", [1, 2, 3])
def test_case_arrays(cases, n):
    import trimesh

    c = cases[n]
    assert c.name == f"synthaorta-{n}" and c.case == n and c.refinement == 8
    assert c.vertices.dtype == np.float64 and c.vertices.shape == (13314, 3)
    assert c.faces.dtype == np.int64 and c.faces.shape == (2 * 13312, 3)
    assert c.faces.min() == 0 and c.faces.max() == len(c.vertices) - 1
    assert np.unique(c.faces).size == len(c.vertices)  # every vertex is used
    m = trimesh.Trimesh(c.vertices, c.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 1e5  # outward, ~150 ml
    assert c.skeleton.shape == (28, 3) and c.skeleton_radii.shape == (28,)
    assert c.skeleton_edges.shape == (27, 2) and c.skeleton_edges.min() == 0
    assert c.main_path.shape == (len(c.main_nodes), 3)
    assert np.array_equal(c.main_path, c.skeleton[c.main_nodes])
    assert np.array_equal(c.main_radius, c.skeleton_radii[c.main_nodes])
    # main aorta 4 -> 21 (one-based): descending end at the bottom, 11-16 mm lumen radius
    assert c.main_nodes[0] == 3 and c.main_nodes[-1] == 20 and len(c.main_nodes) == 22
    assert c.main_path[0, 2] == c.skeleton[:, 2].min()
    length = np.linalg.norm(np.diff(c.main_path, axis=0), axis=1).sum()
    assert 280 < length < 320
    assert np.all((c.main_radius > 10) & (c.main_radius < 16))
    # inner skeleton nodes lie inside the lumen; the leaves lie on the flat end faces
    from jaxcath.meshes.scene import AortaScene

    scene = AortaScene(c.vertices, c.faces)
    leaf = np.bincount(c.skeleton_edges.ravel(), minlength=28) == 1
    assert not scene.outside(c.skeleton[~leaf]).any()
    import open3d as o3d

    d = scene.scene.compute_distance(o3d.core.Tensor(c.skeleton[leaf].astype(np.float32)))
    assert d.numpy().max() < 0.5


def test_flat_closed_ends(cases):
    """The surface closes the 5 vessel ends with flat faces, centred on the skeleton leaves."""
    from jaxcath.anatomy.centerline import find_vessel_ends

    for c in cases.values():
        ends = find_vessel_ends(c.vertices, c.faces)
        assert len(ends) == 5
        deg = np.bincount(c.skeleton_edges.ravel(), minlength=len(c.skeleton))
        leaves = np.flatnonzero(deg == 1)
        for e in ends:
            d = np.linalg.norm(c.skeleton[leaves] - e.centre, axis=1)
            k = leaves[np.argmin(d)]
            assert d.min() < 1.0  # the cut face is centred on a skeleton leaf
            assert e.radius == pytest.approx(c.skeleton_radii[k], rel=0.15)
        # the two widest are the main aorta's ends
        main_ends = {int(c.main_nodes[0]), int(c.main_nodes[-1])}
        widest = {int(leaves[np.argmin(np.linalg.norm(c.skeleton[leaves] - e.centre, axis=1))]) for e in ends[:2]}
        assert widest == main_ends


def test_main_path_message(cases):
    from jaxcath.anatomy.synthaorta import main_skeleton_path

    c = cases[1]
    nodes, msg = main_skeleton_path(c.skeleton, c.skeleton_radii, c.skeleton_edges, c.name)
    assert np.array_equal(nodes, c.main_nodes)
    assert "4->21" in msg and "also the longest" in msg
    # reversed input order gives the same oriented path
    perm = np.arange(28)[::-1]
    inv = np.argsort(perm)
    n2, _ = main_skeleton_path(c.skeleton[perm], c.skeleton_radii[perm], inv[c.skeleton_edges])
    assert np.array_equal(perm[n2], c.main_nodes)


@pytest.mark.parametrize("ref, nquads", [(1, 208), (2, 832), (4, 3328)])
def test_coarser_refinements(ref, nquads):
    from jaxcath.anatomy.synthaorta import read_synthaorta

    c = read_synthaorta(DS, 1, refinement=ref)
    assert c.faces.shape == (2 * nquads, 3) and len(c.vertices) == nquads + 2  # closed sphere
    assert c.refinement == ref


def test_bad_refinement_and_case():
    from jaxcath.anatomy.synthaorta import read_synthaorta

    with pytest.raises(JaxcathError, match="refinement 3"):
        read_synthaorta(DS, 1, refinement=3)
    with pytest.raises(JaxcathError, match="available cases: 1, 2, 3"):
        read_synthaorta(DS, 9)


# --------------------------------------------------------------------------- damaged files
def test_truncated_nodes(tmp_path):
    from jaxcath.anatomy.synthaorta import read_synthaorta

    ds = _fake_dataset(tmp_path)
    f = ds / "MeshNodes" / "MeshNodes_1.bin"
    data = (DS / "MeshNodes" / "MeshNodes_1.bin").read_bytes()
    _replace(f, data[:-5])
    with pytest.raises(JaxcathError, match=r"MeshNodes_1\.bin has \d+ bytes.*truncated") as e:
        read_synthaorta(ds, 1)
    assert "\n" not in str(e.value)
    _replace(f, data[: 12 * 1000])  # whole rows missing: caught by the index range check
    with pytest.raises(JaxcathError, match=r"ConnMatBdry_Ord_1_Ref_8\.bin.*MeshNodes_1\.bin"):
        read_synthaorta(ds, 1)


def test_truncated_skeleton(tmp_path):
    from jaxcath.anatomy.synthaorta import read_synthaorta

    ds = _fake_dataset(tmp_path)
    f = ds / "SkeletonData" / "SkeletonRadii_2.bin"
    _replace(f, (DS / "SkeletonData" / "SkeletonRadii_2.bin").read_bytes()[:-4])
    with pytest.raises(JaxcathError, match=r"SkeletonRadii_2\.bin has 108 bytes, expected 28"):
        read_synthaorta(ds, 2)
    f = ds / "ConnectivityMatrices" / "ConnMatBdry_Ord_1_Ref_4.bin"
    _replace(f, (DS / "ConnectivityMatrices" / "ConnMatBdry_Ord_1_Ref_4.bin").read_bytes()[:-8])
    with pytest.raises(JaxcathError, match=r"ConnMatBdry_Ord_1_Ref_4\.bin has"):
        read_synthaorta(ds, 2, refinement=4)


def test_missing_file(tmp_path):
    from jaxcath.anatomy.synthaorta import read_synthaorta

    ds = _fake_dataset(tmp_path)
    (ds / "SkeletonData" / "SkeletonNodes_3.bin").unlink()
    with pytest.raises(JaxcathError, match=r"SkeletonNodes_3\.bin is missing"):
        read_synthaorta(ds, 3)
