"""A corpus of bad input files, each of which the loaders must reject with a one-line error.

:func:`write_corpus` writes the files into a directory and lists, for each, the substring its
:class:`~jaxcath.errors.JaxcathError` message must contain and which loader rejects it:
``"mesh"`` (:func:`jaxcath.meshes.repair.load_mesh`, i.e. ``aorta.mesh=FILE``) or ``"centerline"``
(:func:`jaxcath.meshes.io.read_centerline`). Every message must also name the file
(``path.name``). Used by tests/test_mesh_io.py and tests/test_repair.py, and by the CLI tests
(no run folder may be written for any of these).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_corpus", "MESH_EXTENSIONS"]

MESH_EXTENSIONS = (".stl", ".obj", ".ply", ".off", ".glb", ".vtp", ".vtk")

_TEXT = "This is a README, not a mesh.\nIt has a few lines of plain text.\n" * 4


def _sphere(radius: float, subdivisions: int = 3):
    """Icosphere vertices (V, 3) and faces (F, 3) of the given radius (file units)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _tube(radius: float = 10.0, length: float = 100.0, rings: int = 11, sections: int = 24):
    """Open tube (no caps) along z: vertices (V, 3), faces (F, 3)."""
    z = np.linspace(0.0, length, rings)
    phi = 2 * np.pi * np.arange(sections) / sections
    v = np.column_stack(
        [np.tile(radius * np.cos(phi), rings), np.tile(radius * np.sin(phi), rings), np.repeat(z, sections)]
    )
    ids = np.arange(rings * sections).reshape(rings, sections)
    a, b = ids[:-1], np.roll(ids[:-1], -1, axis=1)
    c, d = np.roll(ids[1:], -1, axis=1), ids[1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f


def _ascii_stl(vertices: np.ndarray, faces: np.ndarray) -> str:
    """ASCII STL text (``repr`` of floats, so NaN/inf are written as nan/inf)."""
    out = ["solid corpus"]
    for tri in vertices[faces]:
        out += ["  facet normal 0 0 0", "    outer loop"]
        out += ["      vertex " + " ".join(repr(float(x)) for x in p) for p in tri]
        out += ["    endloop", "  endfacet"]
    out.append("endsolid corpus")
    return "\n".join(out) + "\n"


def _ascii_ply(vertices: np.ndarray, faces: np.ndarray | None) -> str:
    """ASCII PLY text; without faces it is a point cloud."""
    n_f = 0 if faces is None else len(faces)
    head = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(vertices)}",
        "property float x",
        "property float y",
        "property float z",
    ]
    if n_f:
        head += [f"element face {n_f}", "property list uchar int vertex_indices"]
    head.append("end_header")
    body = [" ".join(repr(float(x)) for x in p) for p in vertices]
    if n_f:
        body += ["3 " + " ".join(str(int(i)) for i in tri) for tri in faces]
    return "\n".join(head + body) + "\n"


def write_corpus(directory) -> list[tuple[Path, str, str]]:
    """Write the malformed-input corpus.

    Parameters
    ----------
    directory : str or Path
        Existing (or creatable) directory; files are written directly into it.

    Returns
    -------
    list of (path, expected, loader)
        ``expected`` is a substring of the one-line error message; ``loader`` is ``"mesh"``
        or ``"centerline"``.
    """
    import trimesh

    from jaxcath.meshes.io import write_vtk, write_vtp

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out: list[tuple[Path, str, str]] = []

    def add(name: str, content, expected: str, loader: str = "mesh") -> Path:
        p = d / name
        if isinstance(content, str):
            p.write_text(content)
        elif content is not None:
            p.write_bytes(content)
        out.append((p, expected, loader))
        return p

    rng = np.random.default_rng(1234)
    tube_v, tube_f = _tube()

    # Empty files, every mesh format.
    for ext in MESH_EXTENSIONS:
        add(f"empty{ext}", b"", "the file is empty (0 bytes)")

    # A binary STL whose header promises more triangles than the file holds.
    m = trimesh.Trimesh(tube_v, tube_f, process=False)
    full = m.export(file_type="stl")
    add("truncated.stl", full[: 84 + 50 * 100 + 17], "the header says")
    ascii_stl = _ascii_stl(tube_v, tube_f)
    add("truncated_ascii.stl", ascii_stl[: len(ascii_stl) // 2], "truncated ASCII STL")

    # Text that is not a mesh, under mesh extensions.
    add("readme.stl", _TEXT, "not an ASCII STL")
    add("readme.obj", _TEXT, "contains no mesh geometry")
    add("readme.ply", _TEXT, "could not be read as PLY")
    add("readme.off", _TEXT, "could not be read as OFF")
    add("readme.glb", _TEXT, "could not be read as GLB")
    add("readme.vtp", _TEXT, "malformed XML")
    add("readme.vtk", _TEXT, "not a legacy VTK file")

    # Random bytes.
    noise = rng.bytes(4000)
    add("noise.stl", noise, "not an STL file")
    add("noise.ply", noise, "could not be read as PLY")
    add("noise.glb", noise, "could not be read as GLB")
    add("noise.vtp", noise, "malformed XML")
    add("noise.vtk", noise, "not a legacy VTK file")

    # Non-finite coordinates.
    bad = tube_v.copy()
    bad[5, 1] = np.nan
    add("nan_coords.stl", _ascii_stl(bad, tube_f), "NaN or infinite coordinates")
    bad = tube_v.copy()
    bad[7, 2] = np.inf
    add("inf_coords.ply", _ascii_ply(bad, tube_f), "NaN or infinite coordinates")

    # A point cloud: vertices, no faces.
    add("point_cloud.ply", _ascii_ply(tube_v, None), "a point cloud")

    # Too small: a 1 mm cube (12 faces), and a sphere of 1e-3 mm with plenty of faces.
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    add("cube_1mm.stl", cube.export(file_type="stl"), "only 12 faces")
    sv, sf = _sphere(5e-4)
    add("speck.stl", trimesh.Trimesh(sv, sf, process=False).export(file_type="stl"), "too small to be an aorta")
    # Too large: a sphere 10 m across, written in mm.
    sv, sf = _sphere(5000.0)
    add("huge_sphere.obj", trimesh.Trimesh(sv, sf, process=False).export(file_type="obj"), "too large to be an aorta")

    # Wrong kind of path.
    add("aorta.xyz", "0 0 0\n1 0 0\n0 1 0\n", "unsupported mesh format '.xyz'")
    (d / "folder.stl").mkdir(exist_ok=True)
    out.append((d / "folder.stl", "is a directory", "mesh"))
    out.append((d / "missing.stl", "no such file", "mesh"))

    # Damaged VTK files.
    good = d / "_tmp_good.vtp"
    write_vtp(good, tube_v, tube_f, encoding="ascii")
    text = good.read_text()
    good.unlink()
    add("broken_xml.vtp", text.replace("</Polys>", "</Poly>"), "malformed XML")
    add("grid.vtp", text.replace('type="PolyData"', 'type="UnstructuredGrid"'), "not PolyData")
    good = d / "_tmp_good.vtp"
    write_vtp(good, tube_v, tube_f, encoding="binary", compress=True)
    raw = good.read_bytes()
    good.unlink()
    cut = raw.index(b"</DataArray>")
    add("corrupt_zlib.vtp", raw[: cut - 40] + raw[cut:], "could not be read as VTK XML PolyData")
    oob = tube_f.copy()
    oob[3, 1] = len(tube_v) + 50
    p = d / "out_of_range.vtk"
    write_vtk(p, tube_v, oob)
    out.append((p, "face indices out of range", "mesh"))
    p = d / "truncated_binary.vtk"
    write_vtk(p, tube_v, tube_f, binary=True)
    p.write_bytes(p.read_bytes()[:600])
    out.append((p, "binary data truncated", "mesh"))
    tets = (
        "# vtk DataFile Version 3.0\ntets\nASCII\nDATASET UNSTRUCTURED_GRID\n"
        "POINTS 4 float\n0 0 0 100 0 0 0 100 0 0 0 100\nCELLS 1 5\n4 0 1 2 3\n"
        "CELL_TYPES 1\n10\n"
    )
    add("volume.vtk", tets, "no triangle or quad cells")

    # Centre lines.
    line = np.column_stack([np.zeros(20), np.zeros(20), np.linspace(0, 100, 20)])
    csv_rows = lambda pts: "".join(f"{x},{y},{z}\n" for x, y, z in pts)  # noqa: E731
    add("three_points.csv", "x,y,z\n" + csv_rows(line[:3]), "at least 5 points", "centerline")
    add("no_header.csv", csv_rows(line), "no header", "centerline")
    add("wrong_header.csv", "a,b,c\n" + csv_rows(line), "lacks columns x, y and z", "centerline")
    bad_line = line.copy()
    bad_line[4, 0] = np.nan
    add("nan_line.csv", "x,y,z\n" + csv_rows(bad_line), "NaN or infinite", "centerline")
    add("text_value.csv", "x,y,z\n" + csv_rows(line[:6]) + "1.0,abc,2.0\n", "is not a number", "centerline")
    p = d / "wrong_shape.npy"
    np.save(p, line[:, :2])
    out.append((p, "has shape (20, 2)", "centerline"))
    add("not_numpy.npy", _TEXT, "is not a NumPy .npy file", "centerline")
    p = d / "no_lines.vtp"
    write_vtp(p, tube_v, tube_f)
    out.append((p, "has no polyline", "centerline"))
    add("empty_line.csv", b"", "the file is empty (0 bytes)", "centerline")
    add("line.txt", csv_rows(line), "unsupported centre line format '.txt'", "centerline")
    return out
