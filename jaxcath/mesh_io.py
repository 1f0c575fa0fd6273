"""Reading aorta surface meshes and centre lines, and deciding their units.

Surface formats, chosen by extension (case-insensitive):

- ``.stl`` (ASCII and binary; read here, so that a truncated file is reported as such),
- ``.obj``, ``.ply`` (ASCII and binary), ``.off``, ``.glb`` (through trimesh; a glTF scene is
  flattened with its node transforms applied),
- ``.vtp`` (VTK XML PolyData, what VMTK and SimVascular write) and ``.vtk`` (legacy VTK,
  POLYDATA or UNSTRUCTURED_GRID), read here with numpy, ``xml.etree``, ``base64`` and ``zlib``.

Polygons with more than three corners are fan-triangulated. :func:`read_mesh` returns the
coordinates in the file's own units; :func:`detect_units` decides whether they are mm or m.

Every problem is raised as a :class:`~jaxcath.errors.JaxcathError` whose message is one line
that names the file, says what is wrong and what to do; parser tracebacks never escape.
"""

from __future__ import annotations

import base64
import csv
import io
import math
import re
import zlib
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from .errors import JaxcathError

__all__ = [
    "MESH_EXTENSIONS", "CENTERLINE_EXTENSIONS", "read_mesh", "read_centerline", "detect_units",
    "write_vtp", "write_vtk",
]

MESH_EXTENSIONS = (".stl", ".obj", ".ply", ".off", ".glb", ".vtp", ".vtk")
CENTERLINE_EXTENSIONS = (".csv", ".npy", ".vtp", ".vtk")

# An aorta segment (root to abdominal aorta, or a shorter piece of it) has a bounding-box
# diagonal of 50-1000 mm; the same range in metres is 0.05-1 m. The two ranges do not overlap,
# which is what makes the automatic choice safe.
_AORTA_MM = (50.0, 1000.0)
_UNIT_SCALE = {"mm": 1.0, "m": 1000.0}


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------

def _one_line(text: object, limit: int = 160) -> str:
    """``text`` squeezed onto one line of at most ``limit`` characters (for wrapped messages)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _wrap(name: str, what: str, exc: Exception, action: str) -> JaxcathError:
    """A one-line error for a parser exception ``exc`` raised while reading file ``name``."""
    detail = _one_line(exc) or type(exc).__name__
    return JaxcathError(f"{name}: could not be read as {what} ({detail}); {action}")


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
    if path.suffix.lower() not in kinds:
        ext = path.suffix or "(none)"
        raise JaxcathError(f"{name}: unsupported {what} format '{ext}'; use one of {choices}")
    if not path.exists():
        raise JaxcathError(f"{name}: no such file ({path}); check the path")
    if path.is_dir():
        raise JaxcathError(f"{name}: is a directory, not a {what} file; give the path of a "
                           f"{choices} file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise JaxcathError(f"{name}: cannot be read ({_one_line(exc.strerror or exc)}); check "
                           "the file's permissions") from None
    if not data:
        raise JaxcathError(f"{name}: the file is empty (0 bytes); export the "
                           f"{'segmentation' if what == 'mesh' else 'centre line'} again")
    return data


def _looks_like_text(data: bytes) -> bool:
    """True if the first kilobyte is printable ASCII (a text file, not binary)."""
    head = data[:1024]
    return all(32 <= b < 127 or b in (9, 10, 13) for b in head)


def _fan(cells: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Fan-triangulate polygons.

    Parameters
    ----------
    cells : list of ((n_k,) int, (n_k, k) int)
        Cell numbers and polygons, grouped by corner count k (k < 3 is ignored).

    Returns
    -------
    faces : (F, 3) int64
        Triangles (p0, p_j, p_j+1), j = 1..k-2, in cell order; a convex or star-shaped
        polygon stays valid.
    """
    out, keys = [np.zeros((0, 3), np.int64)], [np.zeros(0, np.int64)]
    for ids, c in cells:
        if c.ndim != 2 or c.shape[1] < 3 or len(c) == 0:
            continue
        k = c.shape[1]
        j = np.arange(1, k - 1)
        tri = np.stack([np.repeat(c[:, :1], k - 2, 1), c[:, j], c[:, j + 1]], axis=-1)
        out.append(tri.reshape(-1, 3))
        keys.append(np.repeat(ids, k - 2))
    order = np.argsort(np.concatenate(keys), kind="stable")
    return np.concatenate(out).astype(np.int64)[order]


def _cells_from_offsets(conn: np.ndarray, offsets: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Split a (connectivity, end-offsets) cell list into per-size groups.

    Returns
    -------
    list of ((n_k,) int64 cell numbers, (n_k, k) int64 cells)
    """
    offsets = np.asarray(offsets, np.int64)
    conn = np.asarray(conn, np.int64)
    if len(offsets) == 0:
        return []
    starts = np.concatenate([[0], offsets[:-1]])
    sizes = offsets - starts
    if np.any(sizes < 0) or offsets[-1] > len(conn):
        raise ValueError("cell offsets do not match the connectivity array")
    groups = []
    for k in np.unique(sizes):
        ids = np.flatnonzero(sizes == k)
        groups.append((ids, conn[starts[ids][:, None] + np.arange(k)[None, :]]))
    return groups


def _cells_from_counts(flat: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """(connectivity, end-offsets) of a legacy cell list ``k i1 .. ik  k i1 .. ik ...``."""
    flat = np.asarray(flat, np.int64)
    if n_cells == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    k = int(flat[0])
    if k >= 0 and flat.size == n_cells * (k + 1) and np.all(flat[:: k + 1] == k):
        # The usual case, all cells of one size (e.g. triangles): no walk needed.
        conn = flat.reshape(n_cells, k + 1)[:, 1:].ravel()
        return conn, np.arange(1, n_cells + 1, dtype=np.int64) * k
    # Variable-length cells: their starts are found by walking the counts.
    counts = np.empty(n_cells, np.int64)
    pos = 0
    for i in range(n_cells):
        if pos >= len(flat) or flat[pos] < 0:
            raise ValueError(f"cell list is malformed at cell {i} of {n_cells}")
        counts[i] = flat[pos]
        pos += int(flat[pos]) + 1
    if pos != len(flat):
        raise ValueError("cell list size does not match its counts")
    heads = np.concatenate([[0], np.cumsum(counts[:-1] + 1)])
    return np.delete(flat, heads), np.cumsum(counts)


def _strips(cells: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Triangles (F, 3) of triangle strips (grouped as in :func:`_fan`), in strip order;
    alternate ones are flipped so each strip keeps one orientation."""
    out, keys = [np.zeros((0, 3), np.int64)], [np.zeros(0, np.int64)]
    for ids, c in cells:
        if c.ndim != 2 or c.shape[1] < 3 or len(c) == 0:
            continue
        k = c.shape[1]
        i = np.arange(k - 2)
        a, b, d = c[:, i], c[:, i + 1], c[:, i + 2]
        odd = (i % 2 == 1)[None, :]
        tri = np.stack([np.where(odd, b, a), np.where(odd, a, b), d], axis=-1)
        out.append(tri.reshape(-1, 3))
        keys.append(np.repeat(ids, k - 2))
    order = np.argsort(np.concatenate(keys), kind="stable")
    return np.concatenate(out).astype(np.int64)[order]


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
    if data.lstrip()[:5].lower() == b"solid" and (b"facet" in data[:4096].lower()
                                                 or _looks_like_text(data)):
        return _read_stl_ascii(data, name)
    if count == 0 and n_bytes > 84 and (n_bytes - 84) % 50 == 0:
        # Some exporters leave the triangle count at 0; the records are still there.
        rec = np.frombuffer(data, _STL_RECORD, count=(n_bytes - 84) // 50, offset=84)
        return _soup(rec["v"].reshape(-1, 3))
    if _looks_like_text(data):
        raise JaxcathError(f"{name}: is a text file but not an ASCII STL (it must start with "
                           "'solid' and list 'facet' / 'vertex' records); export the mesh as STL "
                           "again")
    if count > 0 and n_bytes < 84 + 50 * count <= 1000 * n_bytes:
        have = (n_bytes - 84) // 50 if n_bytes >= 84 else 0
        raise JaxcathError(f"{name}: truncated binary STL (the header says {count} triangles, "
                           f"{84 + 50 * count} bytes, but the file has {n_bytes} bytes, "
                           f"{have} triangles); copy or export the file again")
    if count > 0:
        # A header promising a thousand times the file's size is not a cut-off download.
        raise JaxcathError(f"{name}: not an STL file (as binary STL the header says {count} "
                           f"triangles, {84 + 50 * count} bytes, but the file has {n_bytes} "
                           "bytes; it is not ASCII STL either); export the mesh as STL again")
    raise JaxcathError(f"{name}: not an STL file (neither ASCII nor binary STL: {n_bytes} bytes "
                       f"do not match a header of {count} triangles); export the mesh as STL "
                       "again")


_STL_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", re.IGNORECASE)


def _read_stl_ascii(data: bytes, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup of an ASCII STL (``facet ... outer loop / vertex x y z x3 ...``)."""
    rows = _STL_VERTEX.findall(data)
    n_facets = len(re.findall(rb"\bfacet\b", data, re.IGNORECASE))
    if not rows:
        raise JaxcathError(f"{name}: ASCII STL without any 'vertex' records (no triangles); "
                           "export the mesh again")
    if len(rows) % 3 or (n_facets and len(rows) != 3 * n_facets):
        raise JaxcathError(f"{name}: malformed or truncated ASCII STL ({len(rows)} vertex records "
                           f"for {n_facets} facets; each facet needs 3); export the mesh again")
    try:
        pts = np.array(rows, dtype=np.float64)
    except ValueError as exc:
        raise JaxcathError(f"{name}: ASCII STL with a non-numeric vertex coordinate "
                           f"({_one_line(exc)}); export the mesh again") from None
    return _soup(pts)


def _soup(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3F, 3) corner coordinates -> vertices (3F, 3) float64, faces (F, 3) int64 (unmerged)."""
    v = np.asarray(points, np.float64).reshape(-1, 3)
    return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------------------------
# OBJ, PLY, OFF, GLB through trimesh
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
        raise _wrap(name, fmt, exc, f"check that it is a valid {fmt} file or export it again") from None
    verts, faces, offset = [], [], 0
    for g in geoms:
        v = np.asarray(getattr(g, "vertices", np.zeros((0, 3))), np.float64).reshape(-1, 3)
        f = np.asarray(getattr(g, "faces", np.zeros((0, 3))), np.int64) if isinstance(
            g, trimesh.Trimesh) else np.zeros((0, 3), np.int64)
        verts.append(v)
        faces.append(f.reshape(-1, 3) + offset)
        offset += len(v)
    if offset == 0:
        raise JaxcathError(f"{name}: contains no mesh geometry (no vertices found in this {fmt} "
                           "file); check that it is a surface mesh and export it again")
    return np.concatenate(verts), np.concatenate(faces)


# --------------------------------------------------------------------------------------------
# VTK XML PolyData (.vtp)
# --------------------------------------------------------------------------------------------

_VTK_XML_TYPES = {
    "Float32": "f4", "Float64": "f8", "Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2",
    "Int32": "i4", "UInt32": "u4", "Int64": "i8", "UInt64": "u8",
}


def _b64len(n_bytes: int) -> int:
    """Number of base64 characters that encode ``n_bytes`` bytes (with padding)."""
    return 4 * math.ceil(n_bytes / 3)


class _VtpDecoder:
    """Decodes the DataArrays of one VTK XML file (inline ascii/binary and appended data)."""

    def __init__(self, root: ET.Element, appended: bytes | None, appended_encoding: str):
        bo = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
        header = root.get("header_type", "UInt32")
        if header not in ("UInt32", "UInt64"):
            raise ValueError(f"unsupported header_type '{header}'")
        compressor = root.get("compressor", "")
        if compressor and compressor != "vtkZLibDataCompressor":
            raise ValueError(f"unsupported compressor '{compressor}' (only vtkZLibDataCompressor)")
        self.bo = bo
        self.header = np.dtype(bo + _VTK_XML_TYPES[header])
        self.compressed = bool(compressor)
        self.appended = appended
        self.appended_b64 = appended_encoding == "base64"
        if self.appended_b64 and appended is not None:
            self.appended_text = "".join(appended.decode("ascii").split())

    # -- blocks -------------------------------------------------------------------------------
    def _raw_block(self, buf: bytes, pos: int) -> bytes:
        """Payload of a raw (not base64) block ``[header][data]`` starting at ``pos``."""
        hs = self.header.itemsize
        if not self.compressed:
            n = int(np.frombuffer(buf, self.header, 1, pos)[0])
            out = buf[pos + hs: pos + hs + n]
            if len(out) != n:
                raise ValueError("appended data is truncated")
            return out
        nb, _, _ = (int(x) for x in np.frombuffer(buf, self.header, 3, pos))
        sizes = np.frombuffer(buf, self.header, nb, pos + 3 * hs).astype(np.int64)
        start = pos + (3 + nb) * hs
        return self._inflate(buf[start: start + int(sizes.sum())], sizes)

    def _inflate(self, comp: bytes, sizes: np.ndarray) -> bytes:
        """Concatenated zlib blocks of the given compressed sizes, inflated."""
        if len(comp) != int(sizes.sum()):
            raise ValueError("compressed data is truncated")
        bounds = np.concatenate([[0], np.cumsum(sizes)])
        return b"".join(zlib.decompress(comp[a:b]) for a, b in zip(bounds[:-1], bounds[1:]))

    def _b64_block(self, text: str, pos: int) -> bytes:
        """Payload of a base64 block starting at character ``pos``.

        VTK encodes the header and the data separately (two padded base64 runs); some writers
        encode them together. Both are accepted.
        """
        hs = self.header.itemsize
        if not self.compressed:
            lh = _b64len(hs)
            head = base64.b64decode(text[pos: pos + lh])
            n = int(np.frombuffer(head[:hs], self.header)[0])
            if text[pos + lh - 1: pos + lh] == "=":
                out = base64.b64decode(text[pos + lh: pos + lh + _b64len(n)])
            else:
                out = base64.b64decode(text[pos: pos + _b64len(hs + n)])[hs: hs + n]
            if len(out) != n:
                raise ValueError("base64 data is truncated")
            return out
        first = base64.b64decode(text[pos: pos + _b64len(3 * hs)])
        nb = int(np.frombuffer(first[:hs], self.header)[0])
        hbytes = (3 + nb) * hs
        lh = _b64len(hbytes)
        head = base64.b64decode(text[pos: pos + lh])[:hbytes]
        sizes = np.frombuffer(head, self.header, nb, 3 * hs).astype(np.int64)
        total = int(sizes.sum())
        comp = base64.b64decode(text[pos + lh: pos + lh + _b64len(total)])
        if len(comp) != total:  # header and data encoded as one run
            comp = base64.b64decode(text[pos: pos + _b64len(hbytes + total)])[hbytes:]
        return self._inflate(comp, sizes)

    # -- arrays -------------------------------------------------------------------------------
    def array(self, el: ET.Element) -> np.ndarray:
        """The values of a ``<DataArray>`` as a flat numpy array of its declared type."""
        typ = el.get("type", "")
        if typ not in _VTK_XML_TYPES:
            raise ValueError(f"DataArray '{el.get('Name', '')}' has unsupported type '{typ}'")
        dtype = np.dtype(self.bo + _VTK_XML_TYPES[typ])
        fmt = el.get("format", "ascii")
        if fmt == "ascii":
            return np.array((el.text or "").split(), dtype=np.float64 if dtype.kind == "f" else np.int64)
        if fmt == "binary":
            text = "".join((el.text or "").split())
            payload = self._b64_block(text, 0)
        elif fmt == "appended":
            if self.appended is None:
                raise ValueError("DataArray refers to appended data but there is no <AppendedData>")
            offset = int(el.get("offset", "0"))
            payload = (self._b64_block(self.appended_text, offset) if self.appended_b64
                       else self._raw_block(self.appended, offset))
        else:
            raise ValueError(f"DataArray format '{fmt}' is not ascii, binary or appended")
        if len(payload) % dtype.itemsize:
            raise ValueError("binary data length is not a multiple of the value size")
        return np.frombuffer(payload, dtype).astype(np.float64 if dtype.kind == "f" else np.int64)


def _parse_vtp(data: bytes) -> tuple[ET.Element, _VtpDecoder]:
    """XML root and decoder of a .vtp file; raw appended data is cut out before XML parsing
    (it is not valid XML text)."""
    appended, encoding = None, "raw"
    idx = data.find(b"<AppendedData")
    xml = data
    if idx >= 0:
        tag_end = data.index(b">", idx)
        m = re.search(rb'encoding\s*=\s*"(\w+)"', data[idx:tag_end])
        encoding = m.group(1).decode() if m else "raw"
        underscore = data.index(b"_", tag_end)
        end = data.rfind(b"</AppendedData>")
        appended = data[underscore + 1: end if end > underscore else len(data)]
        xml = data[:idx] + b"</VTKFile>"
    root = ET.fromstring(xml)
    if root.tag != "VTKFile":
        raise ValueError(f"the root element is <{root.tag}>, not <VTKFile>")
    return root, _VtpDecoder(root, appended, encoding)


def _vtp_pieces(data: bytes, name: str) -> tuple[ET.Element, _VtpDecoder, list[ET.Element]]:
    """Root, decoder and ``<Piece>`` elements of a VTK XML PolyData file."""
    try:
        root, dec = _parse_vtp(data)
    except ET.ParseError as exc:
        raise JaxcathError(f"{name}: malformed XML ({_one_line(exc)}); the VTP file is damaged, "
                           "export it again") from None
    except Exception as exc:  # noqa: BLE001
        raise _wrap(name, "VTK XML PolyData", exc, "export it again as a .vtp file") from None
    kind = root.get("type", "")
    if kind != "PolyData":
        raise JaxcathError(f"{name}: is a VTK XML file of type '{kind}', not PolyData; save the "
                           "surface as PolyData (.vtp)")
    poly = root.find("PolyData")
    pieces = poly.findall("Piece") if poly is not None else []
    if not pieces:
        raise JaxcathError(f"{name}: VTK PolyData without any <Piece>; export it again")
    return root, dec, pieces


def _vtp_cells(dec: _VtpDecoder, piece: ET.Element, section: str) -> list[np.ndarray]:
    """Per-size cell groups of one topology section (Polys, Strips, Lines) of a Piece."""
    sec = piece.find(section)
    if sec is None:
        return []
    arrays = {el.get("Name"): el for el in sec.findall("DataArray")}
    if "connectivity" not in arrays or "offsets" not in arrays:
        raise ValueError(f"<{section}> lacks its connectivity or offsets array")
    return _cells_from_offsets(dec.array(arrays["connectivity"]), dec.array(arrays["offsets"]))


def _vtp_points(dec: _VtpDecoder, piece: ET.Element) -> np.ndarray:
    """(n, 3) float64 points of a Piece."""
    n = int(piece.get("NumberOfPoints", "0"))
    el = piece.find("Points/DataArray")
    if el is None:
        if n:
            raise ValueError("<Points> has no DataArray")
        return np.zeros((0, 3))
    pts = dec.array(el)
    ncomp = int(el.get("NumberOfComponents", "3"))
    if ncomp != 3 or pts.size != 3 * n:
        raise ValueError(f"Points hold {pts.size} values, expected 3 x NumberOfPoints = {3 * n}")
    return pts.reshape(n, 3)


def _read_vtp(data: bytes, name: str, want: str = "faces"):
    """Points and triangles (``want="faces"``) or polylines (``want="lines"``) of a .vtp file."""
    _, dec, pieces = _vtp_pieces(data, name)
    try:
        verts, faces, lines, offset = [], [], [], 0
        for piece in pieces:
            pts = _vtp_points(dec, piece)
            if want == "faces":
                faces.append(_fan(_vtp_cells(dec, piece, "Polys")) + offset)
                faces.append(_strips(_vtp_cells(dec, piece, "Strips")) + offset)
            else:
                sec = piece.find("Lines")
                if sec is not None:
                    arrays = {el.get("Name"): el for el in sec.findall("DataArray")}
                    conn = dec.array(arrays["connectivity"])
                    offs = dec.array(arrays["offsets"])
                    starts = np.concatenate([[0], offs[:-1]])
                    lines += [conn[a:b] + offset for a, b in zip(starts, offs)]
            verts.append(pts)
            offset += len(pts)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise _wrap(name, "VTK XML PolyData", exc, "export it again as a .vtp file") from None
    v = np.concatenate(verts)
    if want == "faces":
        return v, np.concatenate(faces)
    return v, lines


# --------------------------------------------------------------------------------------------
# legacy VTK (.vtk)
# --------------------------------------------------------------------------------------------

_VTK_LEGACY_TYPES = {
    "bit": "u1", "unsigned_char": "u1", "char": "i1", "unsigned_short": "u2", "short": "i2",
    "unsigned_int": "u4", "int": "i4", "unsigned_long": "u8", "long": "i8", "float": "f4",
    "double": "f8", "vtktypeint64": "i8", "vtktypeuint64": "u8", "vtktypeint32": "i4",
    "vtktypeuint32": "u4", "vtkidtype": "i4",
}
# Cell types of an UNSTRUCTURED_GRID that are surface polygons: triangle, polygon, quad.
_VTK_SURFACE_CELLS = (5, 7, 9)


_WORD = re.compile(rb"\s*(\S+)")


class _LegacyCursor:
    """Reads words and value blocks of a legacy VTK file, ASCII or BINARY (big-endian)."""

    def __init__(self, data: bytes, pos: int, binary: bool):
        self.data, self.pos, self.binary = data, pos, binary

    def word(self) -> str | None:
        """The next whitespace-delimited word, or None at the end of the file."""
        m = _WORD.match(self.data, self.pos)
        if not m:
            return None
        self.pos = m.end()
        return m.group(1).decode("latin-1")

    def int_word(self) -> int:
        w = self.word()
        if w is None:
            raise ValueError("the file ends in the middle of a section header")
        return int(w)

    def values(self, n: int, typ: str) -> np.ndarray:
        """The next ``n`` values of legacy type ``typ`` (float64 or int64)."""
        key = typ.lower()
        if key not in _VTK_LEGACY_TYPES:
            raise ValueError(f"unsupported data type '{typ}'")
        dtype = np.dtype(">" + _VTK_LEGACY_TYPES[key])
        out_t = np.float64 if dtype.kind == "f" else np.int64
        if n == 0:
            return np.zeros(0, out_t)
        if self.binary:
            # Binary data start right after the newline that ends the keyword line.
            nl = self.data.index(b"\n", self.pos)
            start = nl + 1
            end = start + n * dtype.itemsize
            if end > len(self.data):
                raise ValueError(f"binary data truncated (needs {n} x {typ})")
            self.pos = end
            return np.frombuffer(self.data, dtype, n, start).astype(out_t)
        parts = self.data[self.pos:].split(maxsplit=n)
        if len(parts) < n:
            raise ValueError(f"expected {n} values, found {len(parts)}")
        self.pos = len(self.data) - len(parts[n]) if len(parts) > n else len(self.data)
        return np.array(parts[:n], dtype=out_t)

    def skip_block(self) -> None:
        """Skip a ``METADATA`` block (VTK 9 writes one after an array; it ends at a blank line)."""
        m = re.compile(rb"\n[ \t\r]*\n").search(self.data, self.pos)
        self.pos = len(self.data) if m is None else m.end()

    def cells(self, n_cells: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(connectivity, end-offsets) of a cell section in the old (count-prefixed) layout or
        the 5.x layout (``OFFSETS`` / ``CONNECTIVITY`` sub-blocks)."""
        save = self.pos
        w = self.word()
        if w is not None and w.upper() == "OFFSETS":
            offs = self.values(n_cells, self.word())
            if self.word().upper() != "CONNECTIVITY":
                raise ValueError("OFFSETS block not followed by CONNECTIVITY")
            conn = self.values(size, self.word())
            return conn, offs[1:]
        self.pos = save
        # ``size`` counts every integer of the section, the per-cell counts included.
        return _cells_from_counts(self.values(size, "int"), n_cells)


def _parse_legacy(data: bytes, name: str) -> dict:
    """Sections of a legacy VTK file: points, polygons, strips, lines, cells, cell types."""
    lines = data.split(b"\n", 3)
    if len(lines) < 4 or not lines[0].lstrip().lower().startswith(b"# vtk datafile"):
        raise JaxcathError(f"{name}: not a legacy VTK file (the first line must be '# vtk "
                           "DataFile Version ...'); export it again as .vtk or .vtp")
    mode = lines[2].strip().upper()
    if mode not in (b"ASCII", b"BINARY"):
        raise JaxcathError(f"{name}: legacy VTK file with format '{_one_line(lines[2].decode('latin-1'))}' "
                           "(line 3 must be ASCII or BINARY); export it again")
    cur = _LegacyCursor(data, len(lines[0]) + len(lines[1]) + len(lines[2]) + 3, mode == b"BINARY")
    out: dict = {"dataset": None, "points": None, "polys": None, "strips": None, "lines": None,
                 "cells": None, "types": None}
    try:
        while True:
            w = cur.word()
            if w is None:
                break
            key = w.upper()
            if key == "DATASET":
                out["dataset"] = cur.word().upper()
            elif key == "POINTS":
                n = cur.int_word()
                out["points"] = cur.values(3 * n, cur.word()).reshape(n, 3)
            elif key in ("POLYGONS", "TRIANGLE_STRIPS", "LINES", "VERTICES", "CELLS"):
                n, size = cur.int_word(), cur.int_word()
                conn, offs = cur.cells(n, size)
                tag = {"POLYGONS": "polys", "TRIANGLE_STRIPS": "strips", "LINES": "lines",
                       "VERTICES": None, "CELLS": "cells"}[key]
                if tag:
                    out[tag] = (conn, offs)
            elif key == "CELL_TYPES":
                n = cur.int_word()
                out["types"] = cur.values(n, "int")
            elif key == "METADATA":
                cur.skip_block()
            elif key in ("POINT_DATA", "CELL_DATA", "FIELD"):
                break  # attributes follow; the geometry is complete
            else:
                raise ValueError(f"unexpected keyword '{_one_line(w, 40)}'")
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise _wrap(name, "legacy VTK", exc, "export it again as .vtk or .vtp") from None
    if out["dataset"] not in ("POLYDATA", "UNSTRUCTURED_GRID"):
        raise JaxcathError(f"{name}: legacy VTK DATASET '{out['dataset']}' is not POLYDATA or "
                           "UNSTRUCTURED_GRID; save the surface as POLYDATA")
    if out["points"] is None:
        raise JaxcathError(f"{name}: legacy VTK file without a POINTS section; export it again")
    return out


def _read_vtk(data: bytes, name: str, want: str = "faces"):
    """Points and triangles (or polylines, ``want="lines"``) of a legacy .vtk file."""
    sec = _parse_legacy(data, name)
    pts = sec["points"]
    try:
        if want == "lines":
            lines = []
            if sec["lines"] is not None:
                conn, offs = sec["lines"]
                starts = np.concatenate([[0], offs[:-1]])
                lines = [conn[a:b] for a, b in zip(starts, offs)]
            return pts, lines
        faces = [np.zeros((0, 3), np.int64)]
        if sec["polys"] is not None:
            faces.append(_fan(_cells_from_offsets(*sec["polys"])))
        if sec["strips"] is not None:
            faces.append(_strips(_cells_from_offsets(*sec["strips"])))
        if sec["cells"] is not None:
            conn, offs = sec["cells"]
            types = sec["types"]
            if types is None or len(types) != len(offs):
                raise ValueError("CELL_TYPES missing or of the wrong length")
            starts = np.concatenate([[0], offs[:-1]])
            keep = np.isin(types, _VTK_SURFACE_CELLS)
            if not keep.any() and len(types):
                raise JaxcathError(f"{name}: the unstructured grid has no triangle or quad cells "
                                   "(a volume mesh?); extract its surface and save that")
            # Quads are listed in cyclic order (VTK_QUAD), so fans of them are valid.
            sizes = offs - starts
            new_off = np.cumsum(sizes[keep])
            sel = np.repeat(keep, sizes)
            faces.append(_fan(_cells_from_offsets(conn[sel], new_off)))
        return pts, np.concatenate(faces)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise _wrap(name, "legacy VTK", exc, "export it again as .vtk or .vtp") from None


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
        (V = 3F); :func:`jaxcath.repair.repair_mesh` merges it. A point cloud gives F = 0.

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
            v, f = _read_vtp(data, name)
        elif ext == ".vtk":
            v, f = _read_vtk(data, name)
        else:
            v, f = _read_trimesh(data, ext, name)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001 - last line of defence: no traceback escapes
        raise _wrap(name, ext.lstrip(".").upper(), exc, "export the mesh again") from None
    return np.ascontiguousarray(v, np.float64).reshape(-1, 3), np.ascontiguousarray(f, np.int64).reshape(-1, 3)


def _polyline_length(p: np.ndarray) -> float:
    """Arc length (file units) of a polyline (n, 3)."""
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _read_centerline_csv(data: bytes, name: str) -> np.ndarray:
    """(M, 3) points of a CSV with a header naming columns x, y, z (any order, extra columns
    allowed; ``,``, ``;`` or tab separated; spaces around values ignored)."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise JaxcathError(f"{name}: is not a text CSV file (not UTF-8); save the centre line "
                           "as CSV with a header x,y,z") from None
    rows_text = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows_text:
        raise JaxcathError(f"{name}: the CSV has no rows; save the centre line with a header "
                           "x,y,z and one point per row")
    head = rows_text[0]
    delim = max([",", ";", "\t"], key=head.count)
    reader = csv.reader(rows_text, delimiter=delim)
    header = [h.strip().lower() for h in next(reader)]
    if not {"x", "y", "z"} <= set(header):
        if all(_is_number(h) for h in header if h):
            raise JaxcathError(f"{name}: the CSV has no header (the first row is numbers); add a "
                               "first row naming the columns x,y,z")
        raise JaxcathError(f"{name}: the CSV header ({_one_line(','.join(header), 60)}) lacks "
                           "columns x, y and z; name the coordinate columns x,y,z")
    cols = [header.index(c) for c in ("x", "y", "z")]
    pts = []
    for r, row in enumerate(reader, start=2):
        vals = []
        for c, key in zip(cols, "xyz"):
            cell = row[c].strip() if c < len(row) else ""
            try:
                vals.append(float(cell))
            except ValueError:
                raise JaxcathError(f"{name}: row {r}, column {key}: '{_one_line(cell, 30)}' is not "
                                   "a number; fix the CSV") from None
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
            raise JaxcathError(f"{name}: is not a NumPy .npy file (no .npy header); save the "
                               "centre line with numpy.save as an (M, 3) float array")
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as exc:  # noqa: BLE001
            raise _wrap(name, "a NumPy .npy array", exc, "save it with numpy.save as an (M, 3) "
                        "float array") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "fiu":
            raise JaxcathError(f"{name}: has shape {arr.shape} and dtype {arr.dtype}; a centre "
                               "line must be an (M, 3) numeric array of x, y, z points")
        pts = arr.astype(np.float64)
    else:
        reader = _read_vtp if ext == ".vtp" else _read_vtk
        v, lines = reader(data, name, want="lines")
        lines = [ln for ln in lines if len(ln) >= 2]
        if not lines:
            raise JaxcathError(f"{name}: has no polyline (Lines) cells; save the centre line as "
                               "a polyline")
        for ln in lines:
            if ln.min() < 0 or ln.max() >= len(v):
                raise JaxcathError(f"{name}: a polyline refers to point {int(ln.max())} but there "
                                   f"are only {len(v)} points; export it again")
        pts = max((v[ln] for ln in lines), key=_polyline_length)
    if len(pts) < 5:
        raise JaxcathError(f"{name}: a centre line needs at least 5 points, got {len(pts)}; "
                           "export a finer centre line")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise JaxcathError(f"{name}: {int(bad.sum())} centre-line points have NaN or infinite "
                           f"coordinates (first at point {int(np.argmax(bad))}); fix the file")
    return pts


def detect_units(vertices, units: str = "auto", name: str = "mesh") -> tuple[float, str, str]:
    """Decide whether coordinates are in mm or m.

    Parameters
    ----------
    vertices : (V, 3) float, file units
    units : {"auto", "mm", "m"}
        ``"auto"`` looks at the bounding-box diagonal d: 0.05 <= d <= 1 is metres and
        50 <= d <= 1000 is millimetres (an aorta segment is 50-1000 mm); anything else is an
        error. An explicit unit wins, but the converted size must still be 50-1000 mm.
    name : str
        File name for the messages.

    Returns
    -------
    scale : float
        Multiply the coordinates by this to get mm (1 or 1000).
    unit : {"mm", "m"}
    message : str
        One line saying what was decided, e.g. ``"low_tort.stl: extent 0.16 m (bounding-box
        diagonal) -> taken as metres, scaled x1000 to mm"``.
    """
    key = str(units).strip().lower()
    if key not in ("auto", "mm", "m"):
        raise JaxcathError(f"{name}: unknown units '{_one_line(units, 30)}'; use aorta.units=auto, "
                           "mm or m")
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    d = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0
    lo, hi = _AORTA_MM
    if key == "auto":
        if lo / 1000 <= d <= hi / 1000:
            return 1000.0, "m", (f"{name}: extent {d:.3g} m (bounding-box diagonal) -> taken as "
                                 "metres, scaled x1000 to mm")
        if lo <= d <= hi:
            return 1.0, "mm", (f"{name}: extent {d:.3g} mm (bounding-box diagonal) -> taken as "
                               "millimetres")
        if d < lo / 1000:
            why = f"too small to be an aorta in either mm or m (under {lo / 1000:g})"
        elif d > hi:
            why = f"too large to be an aorta in either mm or m (over {hi:g})"
        else:
            why = (f"too large to be an aorta in m and too small in mm (between {hi / 1000:g} and "
                   f"{lo:g})")
        raise JaxcathError(f"{name}: bounding-box diagonal {d:.3g} (file units) is {why}; check "
                           "the file's scale or pass aorta.units=mm|m")
    scale = _UNIT_SCALE[key]
    dmm = d * scale
    if not lo <= dmm <= hi:
        size = "too small" if dmm < lo else "too large"
        raise JaxcathError(f"{name}: with aorta.units={key} the bounding-box diagonal is {dmm:.3g} mm, "
                           f"{size} for an aorta ({lo:g}-{hi:g} mm); check the units or the file")
    word = "metres, scaled x1000 to mm" if key == "m" else "millimetres"
    return scale, key, (f"{name}: extent {dmm:.3g} mm (bounding-box diagonal), units given as "
                        f"{key} -> taken as {word}")


# --------------------------------------------------------------------------------------------
# writers
# --------------------------------------------------------------------------------------------

def _xml_array(values: np.ndarray, vtk_type: str, name: str, ncomp: int, encoding: str,
               compress: bool, header: np.dtype, appended: list, block_size: int) -> str:
    """One ``<DataArray>`` element; binary payloads go to ``appended`` for appended encodings."""
    attrs = f'type="{vtk_type}" Name="{name}"' + (f' NumberOfComponents="{ncomp}"' if ncomp > 1 else "")
    if encoding == "ascii":
        fmt = "%.17g" if vtk_type.startswith("Float") else "%d"
        body = " ".join(fmt % x for x in values.ravel())
        return f'<DataArray {attrs} format="ascii">{body}</DataArray>'
    raw = np.ascontiguousarray(values, "<" + _VTK_XML_TYPES[vtk_type]).tobytes()
    if compress:
        blocks = [raw[i:i + block_size] for i in range(0, len(raw), block_size)] or [b""]
        comp = [zlib.compress(b) for b in blocks]
        last = len(blocks[-1]) if len(blocks[-1]) != block_size else 0
        head = np.array([len(blocks), block_size, last, *map(len, comp)], header).tobytes()
        data = b"".join(comp)
    else:
        head = np.array([len(raw)], header).tobytes()
        data = raw
    if encoding == "binary":
        # Header and data base64-encoded separately, as VTK does.
        body = (base64.b64encode(head) + base64.b64encode(data)).decode("ascii")
        return f'<DataArray {attrs} format="binary">{body}</DataArray>'
    offset = sum(len(b) for b in appended)
    appended.append(head + data if encoding == "appended"
                    else base64.b64encode(head) + base64.b64encode(data))
    return f'<DataArray {attrs} format="appended" offset="{offset}"/>'


def write_vtp(path, vertices, faces=None, *, lines=None, encoding: str = "binary",
              compress: bool = False, header_type: str = "UInt64",
              block_size: int = 32768) -> None:
    """Write a VTK XML PolyData file (triangles and/or polylines).

    Parameters
    ----------
    path : str or Path
    vertices : (V, 3) float, any units (written as Float64)
    faces : (F, 3) int, optional
        Triangles, written as ``Polys``.
    lines : list of (n_i,) int arrays, optional
        Polylines (e.g. a centre line), written as ``Lines``.
    encoding : {"ascii", "binary", "appended", "appended-base64"}
        ``binary`` is base64 inside each DataArray; ``appended`` is raw bytes in an
        ``<AppendedData>`` block.
    compress : bool
        zlib-compress binary payloads (``compressor="vtkZLibDataCompressor"``).
    header_type : {"UInt32", "UInt64"}
    block_size : int, bytes
        Uncompressed size of each zlib block.
    """
    if encoding not in ("ascii", "binary", "appended", "appended-base64"):
        raise ValueError(f"unknown VTP encoding '{encoding}'")
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.zeros((0, 3), np.int64) if faces is None else np.asarray(faces, np.int64).reshape(-1, 3)
    lines = [] if lines is None else [np.asarray(ln, np.int64).ravel() for ln in lines]
    header = np.dtype("<" + _VTK_XML_TYPES[header_type])
    compress = compress and encoding != "ascii"
    app: list[bytes] = []
    arr = lambda vals, typ, nm, nc=1: _xml_array(vals, typ, nm, nc, encoding, compress, header,  # noqa: E731
                                                 app, block_size)
    parts = [f'<Piece NumberOfPoints="{len(v)}" NumberOfVerts="0" NumberOfLines="{len(lines)}" '
             f'NumberOfStrips="0" NumberOfPolys="{len(f)}">',
             "<Points>", arr(v, "Float64", "Points", 3), "</Points>"]
    if len(f):
        parts += ["<Polys>", arr(f.ravel(), "Int64", "connectivity"),
                  arr(np.arange(1, len(f) + 1) * 3, "Int64", "offsets"), "</Polys>"]
    if lines:
        parts += ["<Lines>", arr(np.concatenate(lines), "Int64", "connectivity"),
                  arr(np.cumsum([len(ln) for ln in lines]), "Int64", "offsets"), "</Lines>"]
    parts.append("</Piece>")
    comp_attr = ' compressor="vtkZLibDataCompressor"' if compress else ""
    head = (f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" '
            f'byte_order="LittleEndian" header_type="{header_type}"{comp_attr}>\n<PolyData>\n')
    body = "\n".join(parts) + "\n</PolyData>\n"
    out = (head + body).encode("ascii")
    if app:
        enc = "raw" if encoding == "appended" else "base64"
        out += f'<AppendedData encoding="{enc}">\n_'.encode() + b"".join(app) + b"\n</AppendedData>\n"
    out += b"</VTKFile>\n"
    Path(path).write_bytes(out)


def write_vtk(path, vertices, faces=None, binary: bool = False, *, lines=None) -> None:
    """Write a legacy VTK POLYDATA file (version 3.0 layout).

    Parameters
    ----------
    path : str or Path
    vertices : (V, 3) float, any units (written as double)
    faces : (F, 3) int, optional
        Triangles, written as ``POLYGONS``.
    binary : bool
        BINARY (big-endian) instead of ASCII.
    lines : list of (n_i,) int arrays, optional
        Polylines, written as ``LINES``.
    """
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.zeros((0, 3), np.int64) if faces is None else np.asarray(faces, np.int64).reshape(-1, 3)
    lines = [] if lines is None else [np.asarray(ln, np.int64).ravel() for ln in lines]
    out = [b"# vtk DataFile Version 3.0\njaxcath\n", b"BINARY\n" if binary else b"ASCII\n",
           b"DATASET POLYDATA\n"]

    def block(values: np.ndarray, dtype: str, per_row: int) -> bytes:
        if binary:
            return np.ascontiguousarray(values, dtype).tobytes() + b"\n"
        fmt = "%.17g" if dtype.endswith("f8") else "%d"
        rows = values.reshape(-1, per_row) if per_row else values.reshape(1, -1)
        return "".join(" ".join(fmt % x for x in r) + "\n" for r in rows).encode()

    out += [f"POINTS {len(v)} double\n".encode(), block(v, ">f8", 3)]
    if len(f):
        cells = np.column_stack([np.full(len(f), 3), f])
        out += [f"POLYGONS {len(f)} {cells.size}\n".encode(), block(cells, ">i4", 4)]
    if lines:
        flat = np.concatenate([np.concatenate([[len(ln)], ln]) for ln in lines])
        out += [f"LINES {len(lines)} {flat.size}\n".encode(), block(flat, ">i4", 0)]
    Path(path).write_bytes(b"".join(out))
