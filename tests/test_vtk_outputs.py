"""VTK XML files for ParaView and 3D Slicer, checked with VTK's own reader and writer.

Our ``write_vtp`` (with point, cell and field data, every encoding) is read back by
``vtkXMLPolyDataReader``; files VTK's ``vtkXMLPolyDataWriter`` writes are read by our
``parse_vtp``; a run folder's ``aorta.vtp``, ``centerline.vtp`` and ``catheters/`` (the shared
``small_run`` sweep) are read by VTK and compared with the sweep's result; the contact map
equals a brute-force numpy twin; ``jaxcath export`` writes .vtp and .glb.
"""

from __future__ import annotations

import json
import time
from xml.etree import ElementTree as ET

import numpy as np
import pytest
import trimesh
from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkIOXML import vtkXMLPolyDataReader, vtkXMLPolyDataWriter

from jaxcath import cli
from jaxcath.meshes.scene import AortaScene
from jaxcath.meshes.vtk_xml import parse_vtp, write_vtp
from jaxcath.polyline import arc_length
from jaxcath.report.vtk_files import centerline_frame, contact_map, top_configurations, write_vtk_files

# --------------------------------------------------------------------------------------------
# helpers: VTK's reader and writer
# --------------------------------------------------------------------------------------------


def vtk_read(path) -> vtkPolyData:
    """``vtkXMLPolyDataReader`` output of a file; fails the test on any VTK error."""
    errors = []
    r = vtkXMLPolyDataReader()
    r.AddObserver("ErrorEvent", lambda obj, event: errors.append(event))
    r.SetFileName(str(path))
    r.Update()
    assert not errors and r.GetErrorCode() == 0, f"VTK could not read {path}"
    return r.GetOutput()


def vtk_arrays(data) -> dict[str, np.ndarray]:
    """A vtkPointData/vtkCellData/vtkFieldData's arrays as numpy, by name ((n, k) for k > 1)."""
    out = {}
    for i in range(data.GetNumberOfArrays()):
        a = data.GetAbstractArray(i)
        out[a.GetName()] = (
            vtk_to_numpy(a).reshape(a.GetNumberOfTuples(), -1).squeeze(axis=1)
            if a.GetNumberOfComponents() == 1
            else vtk_to_numpy(a).reshape(a.GetNumberOfTuples(), -1)
        )
    return out


def vtk_cells(cells: vtkCellArray) -> list[np.ndarray]:
    off = vtk_to_numpy(cells.GetOffsetsArray()).astype(np.int64)
    conn = vtk_to_numpy(cells.GetConnectivityArray()).astype(np.int64)
    return [conn[a:b] for a, b in zip(off[:-1], off[1:])]


def vtk_points(poly: vtkPolyData) -> np.ndarray:
    if poly.GetNumberOfPoints() == 0:
        return np.zeros((0, 3))
    return vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)


def _cell_array(cells: list[np.ndarray]) -> vtkCellArray:
    ca = vtkCellArray()
    off = np.concatenate([[0], np.cumsum([len(c) for c in cells])]).astype(np.int64)
    ca.SetData(numpy_to_vtkIdTypeArray(off, deep=True), numpy_to_vtkIdTypeArray(np.concatenate(cells), deep=True))
    return ca


def vtk_polydata(v: np.ndarray, f: np.ndarray, lines=None, point_data=None) -> vtkPolyData:
    poly = vtkPolyData()
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(v, np.float64), deep=True))
    poly.SetPoints(pts)
    poly.SetPolys(_cell_array(list(f)))
    if lines:
        poly.SetLines(_cell_array(lines))
    for name, a in (point_data or {}).items():
        arr = numpy_to_vtk(np.ascontiguousarray(a), deep=True)
        arr.SetName(name)
        poly.GetPointData().AddArray(arr)
    return poly


# --------------------------------------------------------------------------------------------
# write_vtp -> VTK
# --------------------------------------------------------------------------------------------

ENCODINGS = [
    dict(encoding="ascii"),
    dict(encoding="binary"),
    dict(encoding="appended"),
    dict(encoding="appended-base64"),
    dict(encoding="binary", compress=True),
    dict(encoding="appended", compress=True),
    dict(encoding="appended-base64", compress=True),
    dict(encoding="binary", compress=True, block_size=40),  # several zlib blocks per array
    dict(encoding="appended", compress=True, block_size=40, header_type="UInt32"),
    dict(encoding="binary", header_type="UInt32"),
    dict(encoding="appended-base64", header_type="UInt32"),
]


def _sample():
    rng = np.random.default_rng(7)
    v = rng.normal(size=(12, 3)) * 10
    f = np.array([[0, 1, 2], [2, 3, 0], [4, 5, 6], [6, 7, 4]])
    lines = [np.array([8, 9, 10]), np.array([10, 11])]
    point_data = {
        "value": rng.normal(size=12),
        "vector": rng.normal(size=(12, 3)),
        "count": rng.integers(-5, 50, 12),
        "flag": rng.random(12) > 0.5,
    }
    # one row per cell, lines first, then triangles
    cell_data = {"cell_id": np.arange(6) * 10, "pair": rng.normal(size=(6, 2))}
    field_data = {
        "penetration_mm2": np.float64(2.5),
        "n_outside": np.int64(17),
        "series": np.linspace(0, 1, 4),
        "table": rng.normal(size=(2, 3)),
        "ok": np.array([True, False]),
    }
    return v, f, lines, point_data, cell_data, field_data


@pytest.mark.parametrize("kw", ENCODINGS, ids=lambda kw: "-".join(str(x) for x in kw.values()))
def test_write_vtp_data_arrays_read_by_vtk(tmp_path, kw):
    v, f, lines, point_data, cell_data, field_data = _sample()
    path = tmp_path / "s.vtp"
    write_vtp(path, v, f, lines=lines, point_data=point_data, cell_data=cell_data, field_data=field_data, **kw)
    poly = vtk_read(path)
    np.testing.assert_array_equal(vtk_points(poly), v)
    assert [c.tolist() for c in vtk_cells(poly.GetPolys())] == f.tolist()
    assert [c.tolist() for c in vtk_cells(poly.GetLines())] == [ln.tolist() for ln in lines]
    # VTK's cell order: lines (VTK_POLY_LINE, VTK_LINE for two points) before polys (VTK_TRIANGLE)
    assert [poly.GetCellType(i) for i in range(poly.GetNumberOfCells())] == [4, 3, 5, 5, 5, 5]
    for data, want in (
        (poly.GetPointData(), point_data),
        (poly.GetCellData(), cell_data),
        (poly.GetFieldData(), {k: np.atleast_1d(a) for k, a in field_data.items()}),
    ):
        got = vtk_arrays(data)
        assert list(got) == list(want)
        for name, a in want.items():
            b = got[name]
            assert b.shape == a.shape, name
            assert data.GetAbstractArray(name).GetNumberOfComponents() == (a.shape[1] if a.ndim == 2 else 1)
            expect_kind = {"f": "f", "i": "i", "b": "u"}[a.dtype.kind]
            assert b.dtype.kind == expect_kind and b.dtype.itemsize == (1 if a.dtype.kind == "b" else 8), name
            np.testing.assert_array_equal(b, a.astype(b.dtype), err_msg=name)
    # our own reader ignores the data arrays
    v2, f2 = parse_vtp(path.read_bytes(), "s.vtp")
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(f2, f)
    _, lines2 = parse_vtp(path.read_bytes(), "s.vtp", want="lines")
    assert [ln.tolist() for ln in lines2] == [ln.tolist() for ln in lines]


def test_write_vtp_data_array_errors(tmp_path):
    v = np.zeros((4, 3))
    with pytest.raises(ValueError, match="rows, expected 4"):
        write_vtp(tmp_path / "a.vtp", v, point_data={"x": np.zeros(3)})
    with pytest.raises(ValueError, match="rows, expected 1"):
        write_vtp(tmp_path / "a.vtp", v, [[0, 1, 2]], cell_data={"x": np.zeros(2)})
    with pytest.raises(ValueError, match="dtype"):
        write_vtp(tmp_path / "a.vtp", v, point_data={"x": np.array(["a", "b", "c", "d"])})
    with pytest.raises(ValueError, match="dimensions"):
        write_vtp(tmp_path / "a.vtp", v, point_data={"x": np.zeros((4, 2, 2))})


# --------------------------------------------------------------------------------------------
# VTK's writer -> parse_vtp
# --------------------------------------------------------------------------------------------


def _vtk_writer_modes():
    modes = []
    for header in ("UInt32", "UInt64"):
        modes += [
            ("ascii", False, False, header),
            ("binary", False, False, header),
            ("binary", True, False, header),
            ("appended", False, False, header),
            ("appended", True, False, header),
            ("appended", False, True, header),
            ("appended", True, True, header),
        ]
    return modes


@pytest.mark.parametrize("mode,zlib,encode,header", _vtk_writer_modes(), ids=lambda x: str(x))
def test_parse_vtp_reads_vtk_writer_files(tmp_path, mode, zlib, encode, header):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=12.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    poly = vtk_polydata(v, f, lines=[np.array([0, 5, 9])], point_data={"temp": np.arange(len(v), dtype=np.float64)})
    w = vtkXMLPolyDataWriter()
    w.SetInputData(poly)
    w.SetFileName(str(tmp_path / "vtk.vtp"))
    {"ascii": w.SetDataModeToAscii, "binary": w.SetDataModeToBinary, "appended": w.SetDataModeToAppended}[mode]()
    w.SetEncodeAppendedData(encode)
    if zlib:
        w.SetCompressorTypeToZLib()
        w.SetBlockSize(256)  # several blocks per array
    else:
        w.SetCompressorTypeToNone()
    (w.SetHeaderTypeToUInt32 if header == "UInt32" else w.SetHeaderTypeToUInt64)()
    assert w.Write() == 1
    data = (tmp_path / "vtk.vtp").read_bytes()
    assert f'header_type="{header}"'.encode() in data
    assert (b"vtkZLibDataCompressor" in data) == zlib
    v2, f2 = parse_vtp(data, "vtk.vtp")
    np.testing.assert_allclose(v2, v, rtol=0, atol=1e-12 if mode != "ascii" else 1e-5)
    np.testing.assert_array_equal(f2, f)
    _, lines = parse_vtp(data, "vtk.vtp", want="lines")
    assert [ln.tolist() for ln in lines] == [[0, 5, 9]]


# --------------------------------------------------------------------------------------------
# the contact map against a brute-force twin
# --------------------------------------------------------------------------------------------


def _brute_contact_map(wall_v, wall_f, verts, mask):
    """Outside a convex polyhedron: in front of some face plane; nearest vertex: argmin."""
    tri = trimesh.Trimesh(wall_v, wall_f, process=False)
    normals, origins = tri.face_normals, wall_v[wall_f[:, 0]]
    A = len(wall_v)
    count, depth = np.zeros(A, np.int64), np.zeros(A)
    for b in range(verts.shape[0]):
        hit = set()
        for p, m in zip(verts[b], mask[b]):
            if not m or not np.all(np.isfinite(p)):
                continue
            if np.max(np.einsum("fk,fk->f", p - origins, normals)) <= 0:
                continue  # inside
            d = np.linalg.norm(wall_v - p, axis=1)
            i = int(np.argmin(d))
            hit.add(i)
            depth[i] = max(depth[i], d[i])
        for i in hit:
            count[i] += 1
    return count, depth


def test_contact_map_equals_brute_force():
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    wall_v, wall_f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    scene = AortaScene(wall_v, wall_f)
    rng = np.random.default_rng(3)
    normals, origins = sphere.face_normals, wall_v[wall_f[:, 0]]
    pts = rng.uniform(-13, 13, size=(2000, 3))
    signed = np.max(np.einsum("pfk,fk->pf", pts[:, None, :] - origins[None], normals), axis=1)
    pts = pts[np.abs(signed) > 0.3][: 4 * 40]  # clear of the surface: no ray-casting ties
    verts = pts.reshape(4, 40, 3).copy()
    # a mesh touching the same wall vertex twice counts once there, another mesh adds one
    verts[0, 0], verts[0, 1], verts[1, 0] = wall_v[0] * 1.15, wall_v[0] * 1.2, wall_v[0] * 1.1
    mask = np.ones((4, 40), bool)
    mask[2, 30:] = False
    verts[3, 5] = np.nan
    verts[2, 35] = [0.0, 0.0, 30.0]  # far outside but padding
    want_count, want_depth = _brute_contact_map(wall_v, wall_f, verts, mask)
    count, depth = contact_map(scene, verts, mask)
    assert want_count.sum() > 5 and want_count[0] >= 2  # a real test: several meshes share wall vertices
    assert want_depth[0] >= 2.0 - 1e-12
    np.testing.assert_array_equal(count, want_count)
    np.testing.assert_allclose(depth, want_depth, rtol=1e-12, atol=1e-12)
    # vertices a screen proves inside change nothing
    inside = np.linalg.norm(verts, axis=2) < 5.0
    count2, depth2 = contact_map(scene, verts, mask, inside)
    np.testing.assert_array_equal(count2, want_count)
    np.testing.assert_allclose(depth2, want_depth, rtol=1e-12, atol=1e-12)
    # nothing outside: all zero
    c0, d0 = contact_map(scene, verts * 0.01, mask)
    assert not c0.any() and not d0.any()


def test_centerline_frame_is_parallel_transported():
    s = np.linspace(0, 3 * np.pi, 200)
    helix = np.column_stack([20 * np.cos(s), 20 * np.sin(s), 8 * s])
    t, n = centerline_frame(helix)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ik,ik->i", t, n), 0, atol=1e-12)
    exact = np.column_stack([-20 * np.sin(s), 20 * np.cos(s), np.full_like(s, 8.0)])
    exact /= np.linalg.norm(exact, axis=1, keepdims=True)
    assert np.min(np.einsum("ik,ik->i", t, exact)) > 0.999
    # rotation-minimising: dn/ds has no component along the binormal t x n
    dn = np.diff(n, axis=0)
    b = np.cross(t, n)[:-1]
    assert np.max(np.abs(np.einsum("ik,ik->i", dn, b))) < 1e-3
    # a straight line keeps its normal
    line = np.column_stack([np.zeros(10), np.zeros(10), np.arange(10.0)])
    t, n = centerline_frame(line)
    np.testing.assert_allclose(t, np.tile([0, 0, 1.0], (10, 1)))
    np.testing.assert_allclose(n, np.tile(n[0], (10, 1)))


# --------------------------------------------------------------------------------------------
# a run folder
# --------------------------------------------------------------------------------------------


def _pvd(path):
    root = ET.parse(path).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    return [(int(d.get("timestep")), d.get("file")) for d in root.find("Collection").findall("DataSet")]


def test_run_folder_aorta_vtp_contact_map(small_run):
    res = small_run.result
    poly = vtk_read(small_run.folder / "aorta.vtp")
    np.testing.assert_allclose(vtk_points(poly), res.aorta.vertices, rtol=0, atol=1e-12)
    assert [c.tolist() for c in vtk_cells(poly.GetPolys())] == np.asarray(res.aorta.faces).tolist()
    pd = vtk_arrays(poly.GetPointData())
    count, depth = pd["contact_count"], pd["contact_depth_max_mm"]
    assert count.shape == depth.shape == (len(res.aorta.vertices),)
    assert count.min() >= 0 and depth.min() >= 0
    assert np.all(depth[count == 0] == 0)
    top = top_configurations(res)
    assert len(top) == min(res.cfg.output.top, 3)
    in_top = np.isin(res.c, top)
    touching = int(np.sum(in_top & (res.n_outside > 0)))
    if touching:
        assert count.max() > 0 and np.all(depth[count > 0] > 0)
    # each pose with a vertex outside counts at least once, and no vertex more often than there are such poses
    assert count.sum() >= touching and count.max() <= touching
    if res.cfg.penetration.distance == "vertex" and touching:  # an outside vertex adds its depth^2 to d_pj
        assert depth.max() ** 2 <= res.penetration[in_top].max() * (1 + 1e-5) + 1e-6


def test_run_folder_centerline_vtp(small_run):
    res = small_run.result
    cl = res.aorta.centerline
    poly = vtk_read(small_run.folder / "centerline.vtp")
    np.testing.assert_allclose(vtk_points(poly), cl, rtol=0, atol=1e-12)
    assert [c.tolist() for c in vtk_cells(poly.GetLines())] == [list(range(len(cl)))]
    pd = vtk_arrays(poly.GetPointData())
    s = pd["Abscissas"]
    assert np.all(np.diff(s) > 0) and s[0] == 0
    assert s[-1] == pytest.approx(res.aorta.centerline_length_mm, rel=1e-9)
    assert s[-1] == pytest.approx(arc_length(cl)[-1], rel=1e-12)
    assert np.all(pd["MaximumInscribedSphereRadius"] > 0)
    t, n = pd["FrenetTangent"], pd["ParallelTransportNormals"]
    assert t.shape == n.shape == (len(cl), 3)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ik,ik->i", t, n), 0, atol=1e-9)
    # the tangent follows the line
    seg = np.diff(cl, axis=0)
    assert np.min(np.einsum("ik,ik->i", seg, t[:-1])) > 0


def test_run_folder_catheter_time_series(small_run):
    res = small_run.result
    folder = small_run.folder / "catheters"
    top = top_configurations(res)
    assert sorted(p.name for p in folder.glob("*.pvd")) == sorted(f"{res.batch.names[ci]}.pvd" for ci in top)
    s_cl = arc_length(res.aorta.centerline)
    for ci in top:
        name = str(res.batch.names[ci])
        idx = np.nonzero(res.c == ci)[0]
        idx = idx[np.argsort(res.j[idx], kind="stable")]
        entries = _pvd(folder / f"{name}.pvd")
        assert entries == [(k, f"{name}/{name}_{k}.vtp") for k in range(len(idx))]
        pts = res.catheter_points(idx)
        for (k, rel), i, want in zip(entries, idx, pts):
            poly = vtk_read(folder / rel)
            want = want[np.all(np.isfinite(want), axis=1)]
            np.testing.assert_allclose(vtk_points(poly), want, rtol=0, atol=1e-6)
            assert [c.tolist() for c in vtk_cells(poly.GetLines())] == [list(range(len(want)))]
            arc = vtk_arrays(poly.GetPointData())["arc_length_mm"]
            assert arc[0] == 0 and np.all(np.diff(arc) >= 0)
            assert arc[-1] == pytest.approx(res.batch.length[ci], abs=1e-6)
            fd = vtk_arrays(poly.GetFieldData())
            assert fd["position_index"][0] == res.j[i] and fd["status"][0] == res.status[i]
            assert fd["n_outside"][0] == res.n_outside[i]
            assert fd["penetration_mm2"][0] == pytest.approx(res.penetration[i], rel=1e-12, abs=0)
            assert fd["position_mm"][0] == pytest.approx(s_cl[res.j[i]], rel=1e-12)


def test_run_folder_manifest_lists_the_vtk_files(small_run):
    m = json.loads((small_run.folder / "manifest.json").read_text())
    assert {"aorta.vtp", "centerline.vtp"} <= set(m["files"]) and "catheters" not in m["files"]
    assert m["timings_s"]["vtk"] >= 0


def test_write_vtk_files_again_is_the_same(small_run, tmp_path):
    """Deterministic (the run folder's files again byte for byte), and fast: only the top
    configurations are posed."""
    t0 = time.perf_counter()
    files = write_vtk_files(small_run.result, tmp_path)
    wall = time.perf_counter() - t0
    print(f"write_vtk_files: {len(files)} files in {wall:.2f} s")
    assert files[:2] == [tmp_path / "aorta.vtp", tmp_path / "centerline.vtp"]
    for f in files:
        assert f.read_bytes() == (small_run.folder / f.relative_to(tmp_path)).read_bytes(), f
    n_top = int(np.isin(small_run.result.c, top_configurations(small_run.result)).sum())
    assert len(files) == 2 + n_top + len(top_configurations(small_run.result))


# --------------------------------------------------------------------------------------------
# jaxcath export: .vtp and .glb, --name
# --------------------------------------------------------------------------------------------


def test_export_vtp_and_glb(small_run, tmp_path, capsys):
    args = ["export", str(small_run.folder), "--name", "mvmif-20-10", "--position", "2"]
    for name in ("c.vtp", "c.glb", "c.ply"):
        assert cli.main([*args, "-o", str(tmp_path / name)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote {tmp_path / 'c.ply'}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.glb", "c.ply", "c.vtp"]  # no temporary left
    ply = trimesh.load(tmp_path / "c.ply", process=False)
    poly = vtk_read(tmp_path / "c.vtp")
    assert poly.GetNumberOfPoints() == len(ply.vertices)
    np.testing.assert_allclose(vtk_points(poly), ply.vertices, atol=1e-4)
    assert [c.tolist() for c in vtk_cells(poly.GetPolys())] == np.asarray(ply.faces).tolist()
    glb = trimesh.load(tmp_path / "c.glb", force="mesh", process=False)
    assert len(glb.vertices) == len(ply.vertices) and len(glb.faces) == len(ply.faces)
    np.testing.assert_allclose(np.sort(glb.vertices, axis=0), np.sort(ply.vertices, axis=0), atol=1e-4)


def test_export_deprecated_config_option_still_works(small_run, tmp_path, capsys):
    out = tmp_path / "old.ply"
    assert (
        cli.main(["export", str(small_run.folder), "--config", "mvmif-20-10", "--position", "2", "-o", str(out)]) == 0
    )
    assert trimesh.load(out, process=False).vertices.shape[0] > 0
    capsys.readouterr()
    with pytest.raises(SystemExit):
        cli.main(["export", "--help"])
    usage = capsys.readouterr().out
    assert "--name" in usage and "--config" not in usage and ".vtp" in usage and ".glb" in usage
    rc = cli.main(["export", str(small_run.folder), "--position", "2", "-o", str(tmp_path / "x.ply")])
    err = capsys.readouterr().err.rstrip("\n")
    assert rc == 2 and "\n" not in err and "--name" in err and not (tmp_path / "x.ply").exists()
    rc = cli.main(
        ["export", str(small_run.folder), "--name", "mvmif-20-11", "--position", "2", "-o", str(tmp_path / "x.vtp")]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "--name: no configuration 'mvmif-20-11'" in err and not (tmp_path / "x.vtp").exists()
