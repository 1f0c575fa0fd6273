"""VTK XML PolyData (``.vtp``) writer: triangles, polylines and their data arrays.

What ParaView, 3D Slicer and VTK's ``vtkXMLPolyDataReader`` open: DataArrays in ascii, base64
``binary`` (encoded as VTK encodes them), raw or base64
``<AppendedData>``, optionally zlib compressed (``vtkZLibDataCompressor``), with UInt32 or
UInt64 headers. Point, cell and field data are written as ``<PointData>``, ``<CellData>`` and
``<FieldData>``. The reader is :func:`jaxcath.meshes.vtk_xml.parse_vtp`, which re-exports
:func:`write_vtp`.
"""

from __future__ import annotations

import base64
import zlib
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["write_vtp"]

#: VTK XML type names of the values written, and their little-endian numpy dtypes.
_TYPES = {"Float64": "<f8", "Int64": "<i8", "UInt8": "u1", "UInt32": "<u4", "UInt64": "<u8"}
ENCODINGS = ("ascii", "binary", "appended", "appended-base64")


def _xml_array(
    values: np.ndarray,
    vtk_type: str,
    name: str,
    ncomp: int,
    encoding: str,
    compress: bool,
    header: np.dtype,
    appended: list,
    block_size: int,
    extra: str = "",
) -> str:
    """One ``<DataArray>`` element; binary payloads go to ``appended`` for appended encodings."""
    attrs = (
        f'type="{vtk_type}" Name={quoteattr(name)}' + (f' NumberOfComponents="{ncomp}"' if ncomp > 1 else "") + extra
    )
    if encoding == "ascii":
        fmt = "%.17g" if vtk_type.startswith("Float") else "%d"
        body = " ".join(fmt % x for x in values.ravel())
        return f'<DataArray {attrs} format="ascii">{body}</DataArray>'
    raw = np.ascontiguousarray(values, _TYPES[vtk_type]).tobytes()
    if compress:
        blocks = [raw[i : i + block_size] for i in range(0, len(raw), block_size)] or [b""]
        # level 1: about 3x faster than zlib's default 6 and, on meshes and float arrays, a few
        # percent larger (run folders write hundreds of these files)
        comp = [zlib.compress(b, 1) for b in blocks]
        last = len(blocks[-1]) if len(blocks[-1]) != block_size else 0
        head = np.array([len(blocks), block_size, last, *map(len, comp)], header).tobytes()
        data = b"".join(comp)
    else:
        head = np.array([len(raw)], header).tobytes()
        data = raw
    # base64 as VTK writes it: a compressed array's header and data encoded separately, an
    # uncompressed array's as one run (VTK reads cell data in ranges, per cell type, seeking in
    # that one run: a separately padded header shifts every range after the first).
    b64 = (base64.b64encode(head) + base64.b64encode(data)) if compress else base64.b64encode(head + data)
    if encoding == "binary":
        return f'<DataArray {attrs} format="binary">{b64.decode("ascii")}</DataArray>'
    offset = sum(len(b) for b in appended)
    appended.append(head + data if encoding == "appended" else b64)
    return f'<DataArray {attrs} format="appended" offset="{offset}"/>'


def _typed(name: str, values, what: str) -> tuple[np.ndarray, str, int]:
    """A data array as (tuples, components) values, its VTK type and component count.

    Floats are written as Float64, integers as Int64, booleans as UInt8; a 1-D array has one
    component, a 2-D array (n, k) has k, a scalar is one tuple.
    """
    a: np.ndarray = np.asarray(values)
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim > 2:
        raise ValueError(f"{what} '{name}' has {a.ndim} dimensions; give (n,) or (n, components)")
    if a.dtype.kind == "b":
        typ, a = "UInt8", a.astype(np.uint8)
    elif a.dtype.kind in "iu":
        typ, a = "Int64", a.astype(np.int64)
    elif a.dtype.kind == "f":
        typ, a = "Float64", a.astype(np.float64)
    else:
        raise ValueError(f"{what} '{name}' has dtype {a.dtype}; only float, int and bool arrays are written")
    return a, typ, (a.shape[1] if a.ndim == 2 else 1)


def write_vtp(
    path,
    vertices,
    faces=None,
    *,
    lines=None,
    encoding: str = "binary",
    compress: bool = False,
    header_type: str = "UInt64",
    block_size: int = 32768,
    point_data: dict | None = None,
    cell_data: dict | None = None,
    field_data: dict | None = None,
) -> None:
    """Write a VTK XML PolyData file (triangles and/or polylines, with data arrays).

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
    point_data : dict of str to (V,) or (V, k) array, optional
        ``<PointData>``, one value (or k components) per vertex.
    cell_data : dict of str to (L + F,) or (L + F, k) array, optional
        ``<CellData>``, one row per cell in VTK's cell order (verts, lines, strips, polys):
        here the L polylines first, then the F triangles.
    field_data : dict of str to array, optional
        ``<FieldData>`` (whole-dataset values): a scalar is one tuple, (n,) n tuples, (n, k) n
        tuples of k components; written with ``NumberOfTuples``.

    Float arrays are written as Float64, integer arrays as Int64, booleans as UInt8.

    Raises
    ------
    ValueError
        An unknown encoding, or a data array of the wrong length, dimensions or dtype.
    """
    if encoding not in ENCODINGS:
        raise ValueError(f"unknown VTP encoding '{encoding}'")
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.zeros((0, 3), np.int64) if faces is None else np.asarray(faces, np.int64).reshape(-1, 3)
    lines = [] if lines is None else [np.asarray(ln, np.int64).ravel() for ln in lines]
    if header_type not in ("UInt32", "UInt64"):
        raise ValueError(f"unknown VTP header_type '{header_type}' (UInt32 or UInt64)")
    header = np.dtype(_TYPES[header_type])
    compress = compress and encoding != "ascii"
    app: list[bytes] = []

    def arr(vals, typ, nm, nc=1, extra=""):
        return _xml_array(vals, typ, nm, nc, encoding, compress, header, app, block_size, extra)

    def section(tag: str, data: dict | None, n: int | None) -> list[str]:
        """A ``<PointData>``/``<CellData>`` (rows checked against ``n``) or ``<FieldData>`` element."""
        if not data:
            return []
        out = [f"<{tag}>"]
        for name, values in data.items():
            a, typ, nc = _typed(name, values, tag)
            if n is not None and len(a) != n:
                raise ValueError(f"{tag} '{name}' has {len(a)} rows, expected {n}")
            out.append(arr(a, typ, name, nc, f' NumberOfTuples="{len(a)}"' if n is None else ""))
        return out + [f"</{tag}>"]

    parts = section("FieldData", field_data, None)
    parts += [
        f'<Piece NumberOfPoints="{len(v)}" NumberOfVerts="0" NumberOfLines="{len(lines)}" '
        f'NumberOfStrips="0" NumberOfPolys="{len(f)}">'
    ]
    parts += section("PointData", point_data, len(v)) + section("CellData", cell_data, len(lines) + len(f))
    parts += ["<Points>", arr(v, "Float64", "Points", 3), "</Points>"]
    if len(f):
        parts += [
            "<Polys>",
            arr(f.ravel(), "Int64", "connectivity"),
            arr(np.arange(1, len(f) + 1) * 3, "Int64", "offsets"),
            "</Polys>",
        ]
    if lines:
        parts += [
            "<Lines>",
            arr(np.concatenate(lines), "Int64", "connectivity"),
            arr(np.cumsum([len(ln) for ln in lines]), "Int64", "offsets"),
            "</Lines>",
        ]
    parts.append("</Piece>")
    comp_attr = ' compressor="vtkZLibDataCompressor"' if compress else ""
    head = (
        f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" '
        f'byte_order="LittleEndian" header_type="{header_type}"{comp_attr}>\n<PolyData>\n'
    )
    body = "\n".join(parts) + "\n</PolyData>\n"
    out = (head + body).encode("ascii")
    if app:
        enc = "raw" if encoding == "appended" else "base64"
        out += f'<AppendedData encoding="{enc}">\n_'.encode() + b"".join(app) + b"\n</AppendedData>\n"
    out += b"</VTKFile>\n"
    Path(path).write_bytes(out)
