"""Reading aorta surface meshes and centre lines, and deciding their units.

Surface formats, chosen by extension (case-insensitive):

- ``.stl`` (ASCII and binary; read here, so that a truncated file is reported as such),
- ``.obj`` (read with numpy, :mod:`jaxcath.meshes.obj`: negative indices, ``v/vt/vn`` corners,
  polygons, every object and group merged),
- ``.ply`` (ASCII and binary), ``.off``, ``.glb`` (through trimesh; a glTF scene is
  flattened with its node transforms applied),
- ``.vtp`` (VTK XML PolyData, what VMTK and SimVascular write; :mod:`jaxcath.meshes.vtk_xml`) and
  ``.vtk`` (legacy VTK, POLYDATA or UNSTRUCTURED_GRID; :mod:`jaxcath.meshes.vtk_legacy`), read with
  numpy, ``xml.etree``, ``base64`` and ``zlib``.

Polygons with more than three corners are fan-triangulated. :func:`read_mesh` returns the
coordinates in the file's own units; :func:`detect_units` decides whether they are mm or m, or
takes the unit given (mm, cm, m or in: :data:`UNIT_MM`, the one table of units).
The VTK writers :func:`write_vtp` and :func:`write_vtk` are re-exported here.

Every problem is raised as a :class:`~jaxcath.errors.JaxcathError` whose message is one line
that names the file, says what is wrong and what to do; parser tracebacks never escape.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np

from ..errors import JaxcathError, one_line, parse_error
from ..polyline import arc_length
from .geometry import bbox_diagonal
from .obj import parse_obj
from .vtk_legacy import parse_vtk, write_vtk
from .vtk_xml import parse_vtp, write_vtp

__all__ = [
    "MESH_EXTENSIONS",
    "CENTERLINE_EXTENSIONS",
    "UNIT_MM",
    "read_mesh",
    "read_centerline",
    "detect_units",
    "write_vtp",
    "write_vtk",
]

MESH_EXTENSIONS = (".stl", ".obj", ".ply", ".off", ".glb", ".vtp", ".vtk")
CENTERLINE_EXTENSIONS = (".csv", ".npy", ".vtp", ".vtk")

# An aorta segment (root to abdominal aorta, or a shorter piece of it) has a bounding-box
# diagonal of 50-1000 mm; the same range in metres is 0.05-1 m. The two ranges do not overlap,
# which is what makes the automatic choice safe.
_AORTA_MM = (50.0, 1000.0)
#: Millimetres per unit, for every unit ``aorta.units`` and ``centerline --units`` take (and
#: ``auto``, which decides between mm and m).
UNIT_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
_UNIT_WORDS = {
    "mm": "millimetres",
    "cm": "centimetres, scaled x10 to mm",
    "m": "metres, scaled x1000 to mm",
    "in": "inches, scaled x25.4 to mm",
}


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------


def _read_bytes(path: Path, kinds: tuple[str, ...], what: str) -> bytes:
    """The bytes of ``path`` after the checks common to every reader.

    Parameters
    ----------
    path : Path
    kinds : tuple of str
        Accepted extensions (lower case, with the dot).
    what : str
        "mesh" or "centre line", for the messages.
    """
    name = path.name or str(path)
    choices = ", ".join(kinds)
    if path.is_dir():
        raise JaxcathError(f"{name}: is a directory, not a {what} file; give the path of a {choices} file")
    if path.suffix.lower() not in kinds:
        ext = path.suffix or "(none)"
        raise JaxcathError(f"{name}: unsupported {what} format '{ext}'; use one of {choices}")
    if not path.exists():
        raise JaxcathError(f"{name}: no such file ({path}); check the path")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise JaxcathError(
            f"{name}: cannot be read ({one_line(exc.strerror or exc)}); check the file's permissions"
        ) from None
    if not data:
        raise JaxcathError(
            f"{name}: the file is empty (0 bytes); export the "
            f"{'segmentation' if what == 'mesh' else 'centre line'} again"
        )
    return data


def _looks_like_text(data: bytes) -> bool:
    """True if the first kilobyte is printable ASCII (a text file, not binary)."""
    head = data[:1024]
    return all(32 <= b < 127 or b in (9, 10, 13) for b in head)


# --------------------------------------------------------------------------------------------
# STL
# --------------------------------------------------------------------------------------------

_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _read_stl(data: bytes, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup of an ASCII or binary STL: vertices (3F, 3), faces (F, 3)."""
    n_bytes = len(data)
    count = int.from_bytes(data[80:84], "little") if n_bytes >= 84 else -1
    if count >= 0 and n_bytes == 84 + 50 * count:
        rec = np.frombuffer(data, _STL_RECORD, count=count, offset=84)
        return _soup(rec["v"].reshape(-1, 3))
    if data.lstrip()[:5].lower() == b"solid" and (b"facet" in data[:4096].lower() or _looks_like_text(data)):
        return _read_stl_ascii(data, name)
    if count == 0 and n_bytes > 84 and (n_bytes - 84) % 50 == 0:
        # Some exporters leave the triangle count at 0; the records are still there.
        rec = np.frombuffer(data, _STL_RECORD, count=(n_bytes - 84) // 50, offset=84)
        return _soup(rec["v"].reshape(-1, 3))
    if _looks_like_text(data):
        raise JaxcathError(
            f"{name}: is a text file but not an ASCII STL (it must start with "
            "'solid' and list 'facet' / 'vertex' records); export the mesh as STL "
            "again"
        )
    if count > 0 and n_bytes < 84 + 50 * count <= 1000 * n_bytes:
        have = (n_bytes - 84) // 50 if n_bytes >= 84 else 0
        raise JaxcathError(
            f"{name}: truncated binary STL (the header says {count} triangles, "
            f"{84 + 50 * count} bytes, but the file has {n_bytes} bytes, "
            f"{have} triangles); copy or export the file again"
        )
    if count > 0:
        # A header promising a thousand times the file's size is not a cut-off download.
        raise JaxcathError(
            f"{name}: not an STL file (as binary STL the header says {count} "
            f"triangles, {84 + 50 * count} bytes, but the file has {n_bytes} "
            "bytes; it is not ASCII STL either); export the mesh as STL again"
        )
    raise JaxcathError(
        f"{name}: not an STL file (neither ASCII nor binary STL: {n_bytes} bytes "
        f"do not match a header of {count} triangles); export the mesh as STL "
        "again"
    )


_STL_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", re.IGNORECASE)


def _read_stl_ascii(data: bytes, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup of an ASCII STL (``facet ... outer loop / vertex x y z x3 ...``)."""
    rows = _STL_VERTEX.findall(data)
    n_facets = len(re.findall(rb"\bfacet\b", data, re.IGNORECASE))
    if not rows:
        raise JaxcathError(f"{name}: ASCII STL without any 'vertex' records (no triangles); export the mesh again")
    if len(rows) % 3 or (n_facets and len(rows) != 3 * n_facets):
        raise JaxcathError(
            f"{name}: malformed or truncated ASCII STL ({len(rows)} vertex records "
            f"for {n_facets} facets; each facet needs 3); export the mesh again"
        )
    try:
        pts = np.array(rows, dtype=np.float64)
    except ValueError as exc:
        raise JaxcathError(
            f"{name}: ASCII STL with a non-numeric vertex coordinate ({one_line(exc)}); export the mesh again"
        ) from None
    return _soup(pts)


def _soup(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3F, 3) corner coordinates -> vertices (3F, 3) float64, faces (F, 3) int64 (unmerged)."""
    v = np.asarray(points, np.float64).reshape(-1, 3)
    return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------------------------
# PLY, OFF, GLB through trimesh
# --------------------------------------------------------------------------------------------


def _read_trimesh(data: bytes, ext: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of every geometry in a file trimesh reads (node transforms applied)."""
    import trimesh

    fmt = ext.lstrip(".").upper()
    try:
        scene = trimesh.load_scene(io.BytesIO(data), file_type=ext.lstrip("."), process=False)
        geoms = scene.dump(concatenate=False)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001 - any parser failure is the file's fault
        raise parse_error(name, fmt, exc, f"check that it is a valid {fmt} file or export it again") from None
    verts, faces, offset = [], [], 0
    for g in geoms:
        v = np.asarray(getattr(g, "vertices", np.zeros((0, 3))), np.float64).reshape(-1, 3)
        f = (
            np.asarray(getattr(g, "faces", np.zeros((0, 3))), np.int64)
            if isinstance(g, trimesh.Trimesh)
            else np.zeros((0, 3), np.int64)
        )
        verts.append(v)
        faces.append(f.reshape(-1, 3) + offset)
        offset += len(v)
    if offset == 0:
        raise JaxcathError(
            f"{name}: contains no mesh geometry (no vertices found in this {fmt} "
            "file); check that it is a surface mesh and export it again"
        )
    return np.concatenate(verts), np.concatenate(faces)


# --------------------------------------------------------------------------------------------
# public readers
# --------------------------------------------------------------------------------------------


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle surface mesh.

    Parameters
    ----------
    path : str or Path
        ``.stl`` (ASCII/binary), ``.obj``, ``.ply`` (ASCII/binary), ``.off``, ``.glb`` (all
        geometry of the scene, node transforms applied), ``.vtp`` (VTK XML PolyData: Polys and
        Strips; ascii, base64 binary with UInt32/UInt64 headers, zlib-compressed, appended raw
        or base64) or ``.vtk`` (legacy POLYDATA with POLYGONS/TRIANGLE_STRIPS, or
        UNSTRUCTURED_GRID triangles/quads/polygons; ASCII or BINARY).

    Returns
    -------
    vertices : (V, 3) float64, file units (not converted; see :func:`detect_units`)
    faces : (F, 3) int64
        Triangles; polygons are fan-triangulated. STL gives an unmerged triangle soup
        (V = 3F); :func:`jaxcath.meshes.repair.repair_mesh` merges it. A point cloud gives F = 0.

    Raises
    ------
    JaxcathError
        Missing file, directory, empty file, unsupported extension, or a file its parser
        rejects; the message is one line naming the file.
    """
    path = Path(path)
    name = path.name or str(path)
    data = _read_bytes(path, MESH_EXTENSIONS, "mesh")
    ext = path.suffix.lower()
    try:
        if ext == ".stl":
            v, f = _read_stl(data, name)
        elif ext == ".vtp":
            v, f = parse_vtp(data, name)
        elif ext == ".vtk":
            v, f = parse_vtk(data, name)
        elif ext == ".obj":
            v, f = parse_obj(data, name)
        else:
            v, f = _read_trimesh(data, ext, name)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001 - last line of defence: no traceback escapes
        raise parse_error(name, ext.lstrip(".").upper(), exc, "export the mesh again") from None
    return np.ascontiguousarray(v, np.float64).reshape(-1, 3), np.ascontiguousarray(f, np.int64).reshape(-1, 3)


def _read_centerline_csv(data: bytes, name: str) -> np.ndarray:
    """(M, 3) points of a CSV with a header naming columns x, y, z (any order, extra columns
    allowed; ``,``, ``;`` or tab separated; spaces around values ignored)."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise JaxcathError(
            f"{name}: is not a text CSV file (not UTF-8); save the centre line as CSV with a header x,y,z"
        ) from None
    rows_text = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows_text:
        raise JaxcathError(
            f"{name}: the CSV has no rows; save the centre line with a header x,y,z and one point per row"
        )
    head = rows_text[0]
    delim = max([",", ";", "\t"], key=head.count)
    try:
        rows = list(csv.reader(rows_text, delimiter=delim))
    except csv.Error as exc:
        raise JaxcathError(
            f"{name}: is not a readable CSV ({one_line(exc, 60)}); save the centre line as CSV with a header x,y,z"
        ) from None
    reader = iter(rows)
    header = [h.strip().lower() for h in next(reader)]
    if not {"x", "y", "z"} <= set(header):
        if all(_is_number(h) for h in header if h):
            raise JaxcathError(
                f"{name}: the CSV has no header (the first row is numbers); add a first row naming the columns x,y,z"
            )
        raise JaxcathError(
            f"{name}: the CSV header ({one_line(','.join(header), 60)}) lacks "
            "columns x, y and z; name the coordinate columns x,y,z"
        )
    cols = [header.index(c) for c in ("x", "y", "z")]
    pts = []
    for r, row in enumerate(reader, start=2):
        vals = []
        for c, key in zip(cols, "xyz"):
            cell = row[c].strip() if c < len(row) else ""
            try:
                vals.append(float(cell))
            except ValueError:
                raise JaxcathError(
                    f"{name}: row {r}, column {key}: '{one_line(cell, 30)}' is not a number; fix the CSV"
                ) from None
        pts.append(vals)
    return np.array(pts, np.float64).reshape(-1, 3)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_centerline(path) -> np.ndarray:
    """Read a centre line (a polyline through the lumen).

    Parameters
    ----------
    path : str or Path
        ``.csv`` with a header row naming columns ``x``, ``y``, ``z`` (any order, extra columns
        allowed), ``.npy`` holding an (M, 3) array, or ``.vtp`` / ``.vtk`` with polyline cells
        (``Lines``; if there are several, the longest by arc length is taken, as VMTK writes one
        line per outlet).

    Returns
    -------
    points : (M, 3) float64, file units
        M >= 5, all finite.

    Raises
    ------
    JaxcathError
        Missing header, non-numeric values, wrong shape, fewer than 5 points, NaN/inf.
    """
    path = Path(path)
    name = path.name or str(path)
    data = _read_bytes(path, CENTERLINE_EXTENSIONS, "centre line")
    ext = path.suffix.lower()
    if ext == ".csv":
        pts = _read_centerline_csv(data, name)
    elif ext == ".npy":
        if not data.startswith(b"\x93NUMPY"):
            raise JaxcathError(
                f"{name}: is not a NumPy .npy file (no .npy header); save the "
                "centre line with numpy.save as an (M, 3) float array"
            )
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as exc:  # noqa: BLE001
            raise parse_error(
                name, "a NumPy .npy array", exc, "save it with numpy.save as an (M, 3) float array"
            ) from None
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "fiu":
            raise JaxcathError(
                f"{name}: has shape {arr.shape} and dtype {arr.dtype}; a centre "
                "line must be an (M, 3) numeric array of x, y, z points"
            )
        pts = arr.astype(np.float64)
    else:
        reader = parse_vtp if ext == ".vtp" else parse_vtk
        v, lines = reader(data, name, want="lines")
        lines = [ln for ln in lines if len(ln) >= 2]
        if not lines:
            raise JaxcathError(f"{name}: has no polyline (Lines) cells; save the centre line as a polyline")
        for ln in lines:
            if ln.min() < 0 or ln.max() >= len(v):
                raise JaxcathError(
                    f"{name}: a polyline refers to point {int(ln.max())} but there "
                    f"are only {len(v)} points; export it again"
                )
        pts = max((v[ln] for ln in lines), key=lambda p: arc_length(p)[-1] if len(p) > 1 else 0.0)
    if len(pts) < 5:
        raise JaxcathError(f"{name}: a centre line needs at least 5 points, got {len(pts)}; export a finer centre line")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise JaxcathError(
            f"{name}: {int(bad.sum())} centre-line points have NaN or infinite "
            f"coordinates (first at point {int(np.argmax(bad))}); fix the file"
        )
    return pts


def detect_units(vertices, units: str = "auto", name: str = "mesh") -> tuple[float, str, str]:
    """Decide whether coordinates are in mm or m, or take the unit given.

    Parameters
    ----------
    vertices : (V, 3) float, file units
    units : {"auto", "mm", "cm", "m", "in"}
        ``"auto"`` looks at the bounding-box diagonal d: 0.05 <= d <= 1 is metres and
        50 <= d <= 1000 is millimetres (an aorta segment is 50-1000 mm); anything else is an
        error, which names ``cm`` and ``in`` when d lies between the two ranges (1-50, where an
        aorta in cm or inches lies). An explicit unit (:data:`UNIT_MM`) wins, but the converted
        size must still be 50-1000 mm.
    name : str
        File name for the messages.

    Returns
    -------
    scale : float
        Multiply the coordinates by this to get mm (1, 10, 1000 or 25.4).
    unit : {"mm", "cm", "m", "in"}
    message : str
        One line saying what was decided, e.g. ``"low_tort.stl: extent 0.16 m (bounding-box
        diagonal) -> taken as metres, scaled x1000 to mm"``.
    """
    key = str(units).strip().lower()
    if key != "auto" and key not in UNIT_MM:
        raise JaxcathError(f"{name}: unknown units '{one_line(units, 30)}'; use aorta.units=auto, mm, cm, m or in")
    d = bbox_diagonal(np.asarray(vertices, np.float64).reshape(-1, 3))
    lo, hi = _AORTA_MM
    if key == "auto":
        if lo / 1000 <= d <= hi / 1000:
            return (
                1000.0,
                "m",
                (f"{name}: extent {d:.3g} m (bounding-box diagonal) -> taken as metres, scaled x1000 to mm"),
            )
        if lo <= d <= hi:
            return 1.0, "mm", (f"{name}: extent {d:.3g} mm (bounding-box diagonal) -> taken as millimetres")
        if d < lo / 1000:
            why = f"too small to be an aorta in either mm or m (under {lo / 1000:g})"
        elif d > hi:
            why = f"too large to be an aorta in either mm or m (over {hi:g})"
        else:  # where an aorta in cm or inches lies
            raise JaxcathError(
                f"{name}: bounding-box diagonal {d:.3g} (file units) is too large to be an aorta "
                f"in m and too small in mm (between {hi / 1000:g} and {lo:g}); in cm it would be "
                f"{d * UNIT_MM['cm']:.3g} mm, in inches {d * UNIT_MM['in']:.3g} mm: pass "
                "aorta.units=cm|in, or check the file's scale"
            )
        raise JaxcathError(
            f"{name}: bounding-box diagonal {d:.3g} (file units) is {why}; check "
            "the file's scale or pass aorta.units=mm|cm|m|in"
        )
    scale = UNIT_MM[key]
    dmm = d * scale
    if not lo <= dmm <= hi:
        size = "too small" if dmm < lo else "too large"
        raise JaxcathError(
            f"{name}: with aorta.units={key} the bounding-box diagonal is {dmm:.3g} mm, "
            f"{size} for an aorta ({lo:g}-{hi:g} mm); check the units or the file"
        )
    return (
        scale,
        key,
        (f"{name}: extent {dmm:.3g} mm (bounding-box diagonal), units given as {key} -> taken as {_UNIT_WORDS[key]}"),
    )
