"""VTK XML PolyData (``.vtp``, what VMTK and SimVascular write): reader (the writer,
:func:`write_vtp`, is in :mod:`.vtk_xml_write` and re-exported here).

Read with numpy, ``xml.etree``, ``base64`` and ``zlib``: DataArrays in ascii, base64
``binary`` (UInt32 or UInt64 headers, header and data encoded separately or together), zlib
compressed (``vtkZLibDataCompressor``), and ``<AppendedData>`` raw or base64. ``Polys`` are
fan-triangulated, ``Strips`` unrolled, ``Lines`` kept as polylines.

Every problem is raised as a one-line :class:`~jaxcath.errors.JaxcathError` naming the file.
"""

from __future__ import annotations

import base64
import math
import re
import zlib
from xml.etree import ElementTree as ET

import numpy as np

from ..errors import JaxcathError, one_line, parse_error
from .vtk_cells import cells_from_offsets, fan_triangles, split_cells, strip_triangles
from .vtk_xml_write import write_vtp  # re-exported: the writer lives in its own module

__all__ = ["parse_vtp", "write_vtp"]

_VTK_XML_TYPES = {
    "Float32": "f4",
    "Float64": "f8",
    "Int8": "i1",
    "UInt8": "u1",
    "Int16": "i2",
    "UInt16": "u2",
    "Int32": "i4",
    "UInt32": "u4",
    "Int64": "i8",
    "UInt64": "u8",
}


# --------------------------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------------------------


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
            out = buf[pos + hs : pos + hs + n]
            if len(out) != n:
                raise ValueError("appended data is truncated")
            return out
        nb, _, _ = (int(x) for x in np.frombuffer(buf, self.header, 3, pos))
        sizes = np.frombuffer(buf, self.header, nb, pos + 3 * hs).astype(np.int64)
        start = pos + (3 + nb) * hs
        return self._inflate(buf[start : start + int(sizes.sum())], sizes)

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
            head = base64.b64decode(text[pos : pos + lh])
            n = int(np.frombuffer(head[:hs], self.header)[0])
            if text[pos + lh - 1 : pos + lh] == "=":
                out = base64.b64decode(text[pos + lh : pos + lh + _b64len(n)])
            else:
                out = base64.b64decode(text[pos : pos + _b64len(hs + n)])[hs : hs + n]
            if len(out) != n:
                raise ValueError("base64 data is truncated")
            return out
        first = base64.b64decode(text[pos : pos + _b64len(3 * hs)])
        nb = int(np.frombuffer(first[:hs], self.header)[0])
        hbytes = (3 + nb) * hs
        lh = _b64len(hbytes)
        head = base64.b64decode(text[pos : pos + lh])[:hbytes]
        sizes = np.frombuffer(head, self.header, nb, 3 * hs).astype(np.int64)
        total = int(sizes.sum())
        comp = base64.b64decode(text[pos + lh : pos + lh + _b64len(total)])
        if len(comp) != total:  # header and data encoded as one run
            comp = base64.b64decode(text[pos : pos + _b64len(hbytes + total)])[hbytes:]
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
            payload = (
                self._b64_block(self.appended_text, offset)
                if self.appended_b64
                else self._raw_block(self.appended, offset)
            )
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
        appended = data[underscore + 1 : end if end > underscore else len(data)]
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
        raise JaxcathError(
            f"{name}: malformed XML ({one_line(exc)}); the VTP file is damaged, export it again"
        ) from None
    except Exception as exc:  # noqa: BLE001
        raise parse_error(name, "VTK XML PolyData", exc, "export it again as a .vtp file") from None
    kind = root.get("type", "")
    if kind != "PolyData":
        raise JaxcathError(
            f"{name}: is a VTK XML file of type '{kind}', not PolyData; save the surface as PolyData (.vtp)"
        )
    poly = root.find("PolyData")
    pieces = poly.findall("Piece") if poly is not None else []
    if not pieces:
        raise JaxcathError(f"{name}: VTK PolyData without any <Piece>; export it again")
    return root, dec, pieces


def _vtp_cells(dec: _VtpDecoder, piece: ET.Element, section: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per-size cell groups of one topology section (Polys, Strips, Lines) of a Piece."""
    sec = piece.find(section)
    if sec is None:
        return []
    arrays = {el.get("Name"): el for el in sec.findall("DataArray")}
    if "connectivity" not in arrays or "offsets" not in arrays:
        raise ValueError(f"<{section}> lacks its connectivity or offsets array")
    return cells_from_offsets(dec.array(arrays["connectivity"]), dec.array(arrays["offsets"]))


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


def parse_vtp(data: bytes, name: str, want: str = "faces"):
    """Points and triangles, or polylines, of a VTK XML PolyData file (all Pieces).

    Parameters
    ----------
    data : bytes
        The whole file.
    name : str
        File name for the messages.
    want : {"faces", "lines"}
        ``Polys`` and ``Strips`` as triangles, or ``Lines`` as polylines.

    Returns
    -------
    vertices : (V, 3) float64, file units
    faces : (F, 3) int64 (``want="faces"``), or lines : list of (n_i,) int64 (``want="lines"``)

    Raises
    ------
    JaxcathError
        Malformed XML, not PolyData, no Piece, or DataArrays that cannot be decoded.
    """
    _, dec, pieces = _vtp_pieces(data, name)
    try:
        verts, faces, lines, offset = [], [], [], 0
        for piece in pieces:
            pts = _vtp_points(dec, piece)
            if want == "faces":
                faces.append(fan_triangles(_vtp_cells(dec, piece, "Polys")) + offset)
                faces.append(strip_triangles(_vtp_cells(dec, piece, "Strips")) + offset)
            else:
                sec = piece.find("Lines")
                if sec is not None:
                    arrays = {el.get("Name"): el for el in sec.findall("DataArray")}
                    conn = dec.array(arrays["connectivity"])
                    offs = dec.array(arrays["offsets"])
                    lines += [ln + offset for ln in split_cells(conn, offs)]
            verts.append(pts)
            offset += len(pts)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise parse_error(name, "VTK XML PolyData", exc, "export it again as a .vtp file") from None
    v = np.concatenate(verts)
    if want == "faces":
        return v, np.concatenate(faces)
    return v, lines
