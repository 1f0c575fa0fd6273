"""Legacy VTK (``.vtk``, ``# vtk DataFile Version ...``): reader and writer.

Read with numpy, ASCII or BINARY (big-endian): ``DATASET POLYDATA`` (``POLYGONS``,
``TRIANGLE_STRIPS``, ``LINES``) or ``UNSTRUCTURED_GRID`` (its triangle, quad and polygon
cells), in the old count-prefixed cell layout or the 5.x ``OFFSETS`` / ``CONNECTIVITY`` one;
VTK 9 ``METADATA`` blocks are skipped and reading stops at the first attribute section.

Every problem is raised as a one-line :class:`~jaxcath.errors.JaxcathError` naming the file.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import JaxcathError, one_line, parse_error
from .vtk_cells import cells_from_offsets, fan_triangles, split_cells, strip_triangles

__all__ = ["parse_vtk", "write_vtk"]

_VTK_LEGACY_TYPES = {
    "bit": "u1",
    "unsigned_char": "u1",
    "char": "i1",
    "unsigned_short": "u2",
    "short": "i2",
    "unsigned_int": "u4",
    "int": "i4",
    "unsigned_long": "u8",
    "long": "i8",
    "float": "f4",
    "double": "f8",
    "vtktypeint64": "i8",
    "vtktypeuint64": "u8",
    "vtktypeint32": "i4",
    "vtktypeuint32": "u4",
    "vtkidtype": "i4",
}
# Cell types of an UNSTRUCTURED_GRID that are surface polygons: triangle, polygon, quad.
_VTK_SURFACE_CELLS = (5, 7, 9)
# The next whitespace-delimited word; the blank line that ends a METADATA block.
_WORD = re.compile(rb"\s*(\S+)")
_BLANK_LINE = re.compile(rb"\n[ \t\r]*\n")


# --------------------------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------------------------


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

    def need_word(self) -> str:
        """The next word, which must be there (a section header's type or keyword)."""
        w = self.word()
        if w is None:
            raise ValueError("the file ends in the middle of a section header")
        return w

    def int_word(self) -> int:
        return int(self.need_word())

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
        parts = self.data[self.pos :].split(maxsplit=n)
        if len(parts) < n:
            raise ValueError(f"expected {n} values, found {len(parts)}")
        self.pos = len(self.data) - len(parts[n]) if len(parts) > n else len(self.data)
        return np.array(parts[:n], dtype=out_t)

    def skip_block(self) -> None:
        """Skip a ``METADATA`` block (VTK 9 writes one after an array; it ends at a blank line)."""
        m = _BLANK_LINE.search(self.data, self.pos)
        self.pos = len(self.data) if m is None else m.end()

    def cells(self, n_cells: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(connectivity, end-offsets) of a cell section in the old (count-prefixed) layout or
        the 5.x layout (``OFFSETS`` / ``CONNECTIVITY`` sub-blocks)."""
        save = self.pos
        w = self.word()
        if w is not None and w.upper() == "OFFSETS":
            offs = self.values(n_cells, self.need_word())
            if self.need_word().upper() != "CONNECTIVITY":
                raise ValueError("OFFSETS block not followed by CONNECTIVITY")
            conn = self.values(size, self.need_word())
            return conn, offs[1:]
        self.pos = save
        # ``size`` counts every integer of the section, the per-cell counts included.
        return _cells_from_counts(self.values(size, "int"), n_cells)


def _parse_legacy(data: bytes, name: str) -> dict:
    """Sections of a legacy VTK file: points, polygons, strips, lines, cells, cell types."""
    lines = data.split(b"\n", 3)
    if len(lines) < 4 or not lines[0].lstrip().lower().startswith(b"# vtk datafile"):
        raise JaxcathError(
            f"{name}: not a legacy VTK file (the first line must be '# vtk "
            "DataFile Version ...'); export it again as .vtk or .vtp"
        )
    mode = lines[2].strip().upper()
    if mode not in (b"ASCII", b"BINARY"):
        raise JaxcathError(
            f"{name}: legacy VTK file with format '{one_line(lines[2].decode('latin-1'))}' "
            "(line 3 must be ASCII or BINARY); export it again"
        )
    cur = _LegacyCursor(data, len(lines[0]) + len(lines[1]) + len(lines[2]) + 3, mode == b"BINARY")
    out: dict = {
        "dataset": None,
        "points": None,
        "polys": None,
        "strips": None,
        "lines": None,
        "cells": None,
        "types": None,
    }
    try:
        while True:
            w = cur.word()
            if w is None:
                break
            key = w.upper()
            if key == "DATASET":
                out["dataset"] = cur.need_word().upper()
            elif key == "POINTS":
                n = cur.int_word()
                out["points"] = cur.values(3 * n, cur.need_word()).reshape(n, 3)
            elif key in ("POLYGONS", "TRIANGLE_STRIPS", "LINES", "VERTICES", "CELLS"):
                n, size = cur.int_word(), cur.int_word()
                conn, offs = cur.cells(n, size)
                tag = {
                    "POLYGONS": "polys",
                    "TRIANGLE_STRIPS": "strips",
                    "LINES": "lines",
                    "VERTICES": None,
                    "CELLS": "cells",
                }[key]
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
                raise ValueError(f"unexpected keyword '{one_line(w, 40)}'")
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise parse_error(name, "legacy VTK", exc, "export it again as .vtk or .vtp") from None
    if out["dataset"] not in ("POLYDATA", "UNSTRUCTURED_GRID"):
        raise JaxcathError(
            f"{name}: legacy VTK DATASET '{out['dataset']}' is not POLYDATA or "
            "UNSTRUCTURED_GRID; save the surface as POLYDATA"
        )
    if out["points"] is None:
        raise JaxcathError(f"{name}: legacy VTK file without a POINTS section; export it again")
    return out


def parse_vtk(data: bytes, name: str, want: str = "faces"):
    """Points and triangles, or polylines, of a legacy VTK file.

    Parameters
    ----------
    data : bytes
        The whole file.
    name : str
        File name for the messages.
    want : {"faces", "lines"}
        Polygons, strips and unstructured-grid surface cells as triangles, or ``LINES`` as
        polylines.

    Returns
    -------
    vertices : (V, 3) float64, file units
    faces : (F, 3) int64 (``want="faces"``), or lines : list of (n_i,) int64 (``want="lines"``)

    Raises
    ------
    JaxcathError
        Not a legacy VTK file, an unsupported DATASET, no POINTS, a volume-only grid, or
        sections that cannot be parsed.
    """
    sec = _parse_legacy(data, name)
    pts = sec["points"]
    try:
        if want == "lines":
            return pts, [] if sec["lines"] is None else split_cells(*sec["lines"])
        faces = [np.zeros((0, 3), np.int64)]
        if sec["polys"] is not None:
            faces.append(fan_triangles(cells_from_offsets(*sec["polys"])))
        if sec["strips"] is not None:
            faces.append(strip_triangles(cells_from_offsets(*sec["strips"])))
        if sec["cells"] is not None:
            conn, offs = sec["cells"]
            types = sec["types"]
            if types is None or len(types) != len(offs):
                raise ValueError("CELL_TYPES missing or of the wrong length")
            starts = np.concatenate([[0], offs[:-1]])
            keep = np.isin(types, _VTK_SURFACE_CELLS)
            if not keep.any() and len(types):
                raise JaxcathError(
                    f"{name}: the unstructured grid has no triangle or quad cells "
                    "(a volume mesh?); extract its surface and save that"
                )
            # Quads are listed in cyclic order (VTK_QUAD), so fans of them are valid.
            sizes = offs - starts
            new_off = np.cumsum(sizes[keep])
            sel = np.repeat(keep, sizes)
            faces.append(fan_triangles(cells_from_offsets(conn[sel], new_off)))
        return pts, np.concatenate(faces)
    except JaxcathError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise parse_error(name, "legacy VTK", exc, "export it again as .vtk or .vtp") from None


# --------------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------------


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
    out = [b"# vtk DataFile Version 3.0\njaxcath\n", b"BINARY\n" if binary else b"ASCII\n", b"DATASET POLYDATA\n"]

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
