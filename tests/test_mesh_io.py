"""Mesh and centre-line readers, writers and unit detection (jaxcath.meshes.io).

Every format is checked by a round trip of one closed-form open tube (radius 10 mm, length
100 mm, 24 sections, 11 rings): what comes back must be the same triangles on the same
points, up to vertex merging (STL is a triangle soup) and float32 round-off.
"""

from __future__ import annotations

import base64

import numpy as np
import pytest
import trimesh
from malformed_corpus import _tube, write_corpus
from scipy.spatial import cKDTree

from jaxcath.errors import JaxcathError
from jaxcath.meshes.io import detect_units, read_centerline, read_mesh, write_vtk, write_vtp


@pytest.fixture(scope="module")
def tube():
    return _tube()


def same_mesh(v, f, v_ref, f_ref, tol=1e-4):
    """Faces (v, f) equal (v_ref, f_ref) as oriented triangles on the same points."""
    d, idx = cKDTree(v_ref).query(v)
    assert d.max() < tol

    def canon(faces):
        faces = np.asarray(faces)
        k = np.argmin(faces, axis=1)  # rotate each triangle to start at its lowest index
        rolled = np.stack([faces[np.arange(len(faces)), (k + j) % 3] for j in range(3)], axis=1)
        return set(map(tuple, rolled))

    assert canon(idx[f]) == canon(f_ref)


# --------------------------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------------------------

TRIMESH_FORMATS = [
    ("stl", "stl", {}),
    ("stl_ascii", "stl", {}),
    ("obj", "obj", {}),
    ("ply", "ply", {"encoding": "binary"}),
    ("ply", "ply", {"encoding": "ascii"}),
    ("off", "off", {}),
    ("glb", "glb", {}),
]


@pytest.mark.parametrize("file_type,ext,kw", TRIMESH_FORMATS, ids=lambda x: str(x))
def test_trimesh_formats_round_trip(tmp_path, tube, file_type, ext, kw):
    v, f = tube
    path = tmp_path / f"tube_{file_type}{kw.get('encoding', '')}.{ext.upper() if ext == 'stl' else ext}"
    trimesh.Trimesh(v, f, process=False).export(path, file_type=file_type, **kw)
    rv, rf = read_mesh(path)
    assert rv.dtype == np.float64 and rf.dtype == np.int64 and rf.shape[1] == 3
    if ext == "stl":
        assert len(rv) == 3 * len(rf)  # an unmerged soup
    same_mesh(rv, rf, v, f)


VTP_ENCODINGS = [
    dict(encoding="ascii"),
    dict(encoding="binary", header_type="UInt32"),
    dict(encoding="binary", header_type="UInt64"),
    dict(encoding="binary", compress=True, block_size=1000),
    dict(encoding="binary", compress=True, header_type="UInt32"),
    dict(encoding="appended"),
    dict(encoding="appended", compress=True, block_size=777),
    dict(encoding="appended-base64", header_type="UInt32"),
    dict(encoding="appended-base64", compress=True, block_size=1000),
]


@pytest.mark.parametrize("kw", VTP_ENCODINGS, ids=lambda kw: "-".join(map(str, kw.values())))
def test_vtp_round_trip(tmp_path, tube, kw):
    v, f = tube
    path = tmp_path / "tube.vtp"
    write_vtp(path, v, f, **kw)
    rv, rf = read_mesh(path)
    np.testing.assert_array_equal(rv, v)
    np.testing.assert_array_equal(rf, f)


@pytest.mark.parametrize("binary", [False, True])
def test_vtk_round_trip(tmp_path, tube, binary):
    v, f = tube
    path = tmp_path / "tube.VTK"
    write_vtk(path, v, f, binary=binary)
    rv, rf = read_mesh(path)
    np.testing.assert_allclose(rv, v, atol=1e-12)
    np.testing.assert_array_equal(rf, f)


def test_vtp_joint_base64_polygons_and_strips(tmp_path):
    """Header and data base64-encoded as one run (some writers do); a quad fan-triangulated;
    a triangle strip of 5 points -> 3 triangles of one orientation."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)

    def joint(values, typ):
        raw = np.asarray(values, typ).tobytes()
        return base64.b64encode(np.array([len(raw)], "<u4").tobytes() + raw).decode()

    arr = lambda vals, typ, name, nc="": (  # noqa: E731
        f'<DataArray type="{typ}" Name="{name}" {nc} format="binary">'
        f"{joint(vals, {'Float32': '<f4', 'Int32': '<i4'}[typ])}</DataArray>"
    )
    ncomp3 = 'NumberOfComponents="3"'
    xml = (
        '<?xml version="1.0"?><VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">'
        '<PolyData><Piece NumberOfPoints="6" NumberOfPolys="1" NumberOfStrips="1">'
        f"<Points>{arr(pts.ravel(), 'Float32', 'p', ncomp3)}</Points>"
        f"<Polys>{arr([0, 1, 2, 3], 'Int32', 'connectivity')}{arr([4], 'Int32', 'offsets')}</Polys>"
        f"<Strips>{arr([0, 3, 1, 2, 4, 5], 'Int32', 'connectivity')}{arr([6], 'Int32', 'offsets')}"
        "</Strips></Piece></PolyData></VTKFile>"
    )
    path = tmp_path / "mixed.vtp"
    path.write_text(xml)
    v, f = read_mesh(path)
    np.testing.assert_allclose(v, pts)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2], [1, 2, 4], [4, 2, 5]])
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    assert np.all(normals[2:] * normals[2] > 0)  # the strip keeps one orientation


def test_vtk_51_offsets_and_unstructured_quads(tmp_path):
    """The VTK 9 layout (OFFSETS/CONNECTIVITY, a METADATA block), and an unstructured grid
    whose quads and triangles are kept and whose tetrahedron is skipped."""
    v51 = (
        "# vtk DataFile Version 5.1\nnew layout\nASCII\nDATASET POLYDATA\n"
        "POINTS 4 float\n0 0 0 1 0 0 1 1 0 0 1 0\n"
        "METADATA\nINFORMATION 1\nNAME L2_NORM_RANGE LOCATION vtkDataArray\nDATA 2 0 1.4\n\n"
        "POLYGONS 2 4\nOFFSETS vtktypeint64\n0 4\nCONNECTIVITY vtktypeint64\n0 1 2 3\n"
        "CELL_DATA 1\nSCALARS c float 1\nLOOKUP_TABLE default\n7\n"
    )
    (tmp_path / "a.vtk").write_text(v51)
    _, f = read_mesh(tmp_path / "a.vtk")
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3]])
    ug = (
        "# vtk DataFile Version 3.0\nmixed cells\nASCII\nDATASET UNSTRUCTURED_GRID\n"
        "POINTS 5 double\n0 0 0 1 0 0 1 1 0 0 1 0 0 0 1\n"
        "CELLS 3 14\n4 0 1 2 3\n3 0 1 4\n4 0 1 2 4\nCELL_TYPES 3\n9\n5\n10\n"
    )
    (tmp_path / "b.vtk").write_text(ug)
    _, f = read_mesh(tmp_path / "b.vtk")
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])  # the tet is skipped


def test_glb_scene_applies_node_transforms(tmp_path, tube):
    v, f = tube
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(v, f, process=False), node_name="a", geom_name="a")
    shift = trimesh.transformations.translation_matrix([50.0, 0.0, 0.0])
    scene.add_geometry(trimesh.Trimesh(v, f, process=False), node_name="b", geom_name="b", transform=shift)
    scene.export(tmp_path / "two.glb")
    rv, rf = read_mesh(tmp_path / "two.glb")
    assert len(rf) == 2 * len(f)
    both = np.concatenate([v, v + [50.0, 0.0, 0.0]])
    same_mesh(rv, rf, both, np.concatenate([f, f + len(v)]))


# --------------------------------------------------------------------------------------------
# OBJ per the format (issue 22, finding 5)
# --------------------------------------------------------------------------------------------


def _obj_text(v, f, negative=False, interleave=False, corner="{}"):
    """The tube as OBJ: all vertices then all faces, or each face after the vertices it is
    the first to use (so a negative index counts back from the vertices defined so far)."""
    vline = lambda p: "v {:.17g} {:.17g} {:.17g}".format(*p)  # noqa: E731
    if not interleave:
        lines = [vline(p) for p in v]
        lines += ["f " + " ".join(corner.format(i - len(v) if negative else i + 1) for i in tri) for tri in f]
        return "\n".join(lines) + "\n"
    lines, defined = [], 0
    for tri in f:
        while defined <= tri.max():
            lines.append(vline(v[defined]))
            defined += 1
        lines.append("f " + " ".join(corner.format(i - defined if negative else i + 1) for i in tri))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("interleave", [False, True])
@pytest.mark.parametrize("corner", ["{}", "{}/1", "{}//1", "{}/1/1"])
def test_obj_negative_indices_equal_positive(tmp_path, tube, interleave, corner):
    v, f = tube
    (tmp_path / "pos.obj").write_text(_obj_text(v, f, False, interleave, corner))
    (tmp_path / "neg.obj").write_text(_obj_text(v, f, True, interleave, corner))
    pv, pf = read_mesh(tmp_path / "pos.obj")
    nv, nf = read_mesh(tmp_path / "neg.obj")
    np.testing.assert_array_equal(pv, v)
    np.testing.assert_array_equal(pf, f)
    np.testing.assert_array_equal(nv, pv)
    np.testing.assert_array_equal(nf, pf)


BLENDER_OBJ = """\
# Blender 4.1.1
# www.blender.org
mtllib aorta.mtl
o Cube
v 1.000000 1.000000 -1.000000
v 1.000000 -1.000000 -1.000000
v 1.000000 1.000000 1.000000
v 1.000000 -1.000000 1.000000
v -1.000000 1.000000 -1.000000
v -1.000000 -1.000000 -1.000000
v -1.000000 1.000000 1.000000
v -1.000000 -1.000000 1.000000
vn -0.0000 1.0000 -0.0000
vn -0.0000 -0.0000 1.0000
vn -1.0000 -0.0000 -0.0000
vn -0.0000 -1.0000 -0.0000
vn 1.0000 -0.0000 -0.0000
vn -0.0000 -0.0000 -1.0000
vt 0.625000 0.500000
vt 0.875000 0.500000
vt 0.875000 0.750000
vt 0.625000 0.750000
s 0
usemtl Material
f 1/1/1 5/2/1 7/3/1 3/4/1
f 4/4/2 3/4/2 7/3/2 8/1/2
f 8/1/3 7/3/3 5/2/3 6/1/3
f 6/1/4 2/2/4 4/3/4 8/4/4
f 2/1/5 1/2/5 3/3/5 4/4/5
f 6/1/6 5/2/6 1/3/6 2/4/6
o Wedge
  # an indented comment, a group, smoothing off, a polyline and a curve parameter (ignored)
g wedge_group
v 3 0 0 # a trailing comment
v 4 0 0
v 3 1 0
v 3 0 \\
  1
vp 0.5
s off
l 1 2
f -4/1 -3/2 -2/3
f 9//1 10//1 \\
   12//1
f 10 11 12 9 # a quad written with plain indices
"""


def test_obj_blender_style_objects_groups_and_polygons(tmp_path):
    """Header comments, mtllib, two objects, vt/vn, v/vt/vn and v//vn corners, quads, a
    backslash continuation, CRLF and CR line ends and a byte-order mark: every object in one
    surface, quads fanned."""
    cube = [
        [0, 4, 6],
        [0, 6, 2],
        [3, 2, 6],
        [3, 6, 7],
        [7, 6, 4],
        [7, 4, 5],
        [5, 1, 3],
        [5, 3, 7],
        [1, 0, 2],
        [1, 2, 3],
        [5, 4, 0],
        [5, 0, 1],
    ]
    want_f = cube + [[8, 9, 10], [8, 9, 11], [9, 10, 11], [9, 11, 8]]
    for newline, bom in (("\n", b""), ("\r\n", b"\xef\xbb\xbf"), ("\r", b"")):
        path = tmp_path / "blender.obj"
        path.write_bytes(bom + BLENDER_OBJ.replace("\n", newline).encode())
        v, f = read_mesh(path)
        assert v.shape == (12, 3) and v.dtype == np.float64
        np.testing.assert_array_equal(v[8:], [[3, 0, 0], [4, 0, 0], [3, 1, 0], [3, 0, 1]])
        np.testing.assert_array_equal(v[0], [1, 1, -1])
        np.testing.assert_array_equal(f, want_f)


@pytest.mark.parametrize(
    "kw", [{}, {"include_normals": True}, {"include_texture": True}], ids=["plain", "normals", "texture"]
)
def test_obj_written_by_trimesh_reads_back_equal(tmp_path, tube, kw):
    v, f = tube
    m = trimesh.Trimesh(v, f, process=False)
    if kw.get("include_texture"):
        m.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(0).random((len(v), 2)))
    (tmp_path / "t.obj").write_text(m.export(file_type="obj", **kw))
    rv, rf = read_mesh(tmp_path / "t.obj")
    np.testing.assert_allclose(rv, v, atol=1e-6)
    np.testing.assert_array_equal(rf, f)


@pytest.mark.parametrize(
    "faces, fragment",
    [
        ("f 1 2 3\nf 0 1 2\n", "line 7: face index 0 is out of range (OBJ indices start at 1"),
        ("f 1 2 3\nf 1 2 5\n", "line 7: face index 5 is out of range (the file has 4 vertices)"),
        ("f -1 -2 -3\n\nf -1 -2 -5\n", "line 8: face index -5 is out of range (4 vertices are defined before"),
        ("v 2 2 2\nf 1 2 3 \\\n 4\nf 1 2 6\n", "line 9: face index 6 is out of range (the file has 5 vertices)"),
        ("f 1 2\n", "line 6: a face needs at least 3 corners, this one has 2"),
        ("f 1 2 x\n", "line 6: a face index is not an integer"),
        ("f 1/1 /2 3\n", "line 6: a face corner has no vertex index"),
        ("v 1 2\nf 1 2 3\n", "line 6: a vertex needs 3 coordinates (x y z), this one has 2"),
        ("v 1 2 z\n", "line 6: a vertex coordinate is not a number"),
    ],
)
def test_obj_malformed_statement_names_the_line(tmp_path, faces, fragment):
    path = tmp_path / "bad.obj"
    path.write_text("# a square\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n" + faces)
    with pytest.raises(JaxcathError) as ei:
        read_mesh(path)
    msg = str(ei.value)
    assert msg.startswith("bad.obj: ") and fragment in msg and "\n" not in msg, msg


@pytest.mark.slow
def test_obj_of_two_million_faces_loads_in_seconds(tmp_path):
    """The reader is linear and vectorised (another module repairs 2 M-face meshes)."""
    import time

    # 1 M vertices, then 1 M quads (2 M triangles) counting back from the last vertex
    path = tmp_path / "big.obj"
    path.write_bytes(
        b"# big\no big\n"
        + b"v 12.3456789 -45.6789012 789.0123456\n" * 1_000_000
        + b"vt 0.5 0.5\nvn 0 0 1\n"
        + b"f -4/1/1 -3/1/1 -2/1/1 -1/1/1\n" * 1_000_000
    )
    t0 = time.perf_counter()
    v, f = read_mesh(path)
    seconds = time.perf_counter() - t0
    assert v.shape == (1_000_000, 3) and f.shape == (2_000_000, 3)
    np.testing.assert_array_equal(v[-1], [12.3456789, -45.6789012, 789.0123456])
    np.testing.assert_array_equal(f[-2:], [[999_996, 999_997, 999_998], [999_996, 999_998, 999_999]])
    assert seconds < 15.0, seconds  # about 2 s on a 2-core VM (trimesh: 10 s, and every face wrong)


# --------------------------------------------------------------------------------------------
# centre lines
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def helix():
    s = np.linspace(0, 3 * np.pi, 40)
    return np.column_stack([20 * np.cos(s), 20 * np.sin(s), 10 * s])


def test_centerline_csv_by_header(tmp_path, helix):
    rows = "".join(f" {i} , {z!r},{x!r} ,  {y!r}\n" for i, (x, y, z) in enumerate(helix.tolist()))
    (tmp_path / "c.csv").write_text("id, Z ,x,y\n" + rows)
    np.testing.assert_allclose(read_centerline(tmp_path / "c.csv"), helix)
    semi = "".join(f"{x!r};{y!r};{z!r}\n" for x, y, z in helix.tolist())
    (tmp_path / "d.CSV").write_text("x;y;z\n" + semi)
    np.testing.assert_allclose(read_centerline(tmp_path / "d.CSV"), helix)


def test_centerline_npy(tmp_path, helix):
    np.save(tmp_path / "c.npy", helix.astype(np.float32))
    np.testing.assert_allclose(read_centerline(tmp_path / "c.npy"), helix, rtol=1e-6)


@pytest.mark.parametrize("fmt", ["vtp-ascii", "vtp-binary", "vtp-appended", "vtk-ascii", "vtk-binary"])
def test_centerline_polyline_takes_the_longest(tmp_path, helix, fmt):
    branch = np.column_stack([np.linspace(0, 30, 8), np.full(8, 5.0), np.zeros(8)])
    pts = np.concatenate([branch, helix])
    lines = [np.arange(8), np.arange(8, 8 + len(helix))]
    path = tmp_path / f"cl.{fmt[:3]}"
    if fmt.startswith("vtp"):
        write_vtp(path, pts, lines=lines, encoding=fmt[4:])
    else:
        write_vtk(path, pts, lines=lines, binary=fmt.endswith("binary"))
    np.testing.assert_allclose(read_centerline(path), helix)


# --------------------------------------------------------------------------------------------
# units
# --------------------------------------------------------------------------------------------


def test_units_auto_metres_and_millimetres(tube):
    v, _ = tube  # diagonal sqrt(20^2 + 20^2 + 100^2) ~ 104 mm
    scale, unit, msg = detect_units(v / 1000, name="low_tort.stl")
    assert (scale, unit) == (1000.0, "m")
    assert msg == ("low_tort.stl: extent 0.104 m (bounding-box diagonal) -> taken as metres, scaled x1000 to mm")
    scale, unit, msg = detect_units(v, name="a.stl")
    assert (scale, unit) == (1.0, "mm") and "taken as millimetres" in msg and "\n" not in msg


def test_units_explicit_wins_but_is_size_checked(tube):
    v, _ = tube
    assert detect_units(v / 1000, units="m")[:2] == (1000.0, "m")
    assert detect_units(v, units="MM")[:2] == (1.0, "mm")
    with pytest.raises(JaxcathError, match=r"a\.stl: with aorta\.units=m .* too large"):
        detect_units(v, units="m", name="a.stl")  # 104 m
    with pytest.raises(JaxcathError, match=r"a\.stl: with aorta\.units=mm .* too small"):
        detect_units(v / 1000, units="mm", name="a.stl")  # 0.1 mm


@pytest.mark.parametrize(
    "factor,word,options",
    [
        (1e-5, "too small", "aorta.units=mm|cm|m|in"),
        (100.0, "too large", "aorta.units=mm|cm|m|in"),
        (0.1, "too large to be an aorta in m and too small in mm", "aorta.units=cm|in"),
    ],
)
def test_units_auto_rejects_sizes(tube, factor, word, options):
    v, _ = tube
    with pytest.raises(JaxcathError) as ei:
        detect_units(v * factor, name="x.ply")
    msg = str(ei.value)
    assert word in msg and options in msg and msg.startswith("x.ply: ") and "\n" not in msg


@pytest.mark.parametrize("unit, per_mm", [("cm", 0.1), ("in", 1 / 25.4), ("m", 1e-3), ("mm", 1.0)])
def test_units_cm_and_inches_given(tube, unit, per_mm):
    """Issue 22, finding 8: a mesh in cm or inches loads when its unit is given; auto, which
    decides between mm and m only, names cm and in for the tube's 10-cm / 4-inch size."""
    v, _ = tube
    scale, key, msg = detect_units(v * per_mm, units=unit, name="t.obj")
    assert key == unit and msg.startswith("t.obj: ") and f"units given as {unit}" in msg
    np.testing.assert_allclose(v * per_mm * scale, v, rtol=1e-12, atol=1e-12)
    if unit in ("cm", "in"):
        with pytest.raises(JaxcathError, match=r"in cm it would be .* pass aorta.units=cm\|in"):
            detect_units(v * per_mm, name="t.obj")
    with pytest.raises(JaxcathError, match=f"with aorta.units={unit} the bounding-box diagonal is"):
        detect_units(v * per_mm * 1e-3, units=unit)


def test_units_unknown_string(tube):
    with pytest.raises(JaxcathError, match="unknown units 'ft'; use aorta.units=auto, mm, cm, m or in"):
        detect_units(tube[0], units="ft")


# --------------------------------------------------------------------------------------------
# malformed centre lines (the mesh part of the corpus is in test_repair.py)
# --------------------------------------------------------------------------------------------


def test_centerline_corpus_rejected(tmp_path):
    cases = [c for c in write_corpus(tmp_path) if c[2] == "centerline"]
    assert len(cases) >= 8
    for path, expected, _ in cases:
        with pytest.raises(JaxcathError) as ei:
            read_centerline(path)
        msg = str(ei.value)
        assert "\n" not in msg and path.name in msg and expected in msg, msg
