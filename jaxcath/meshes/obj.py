"""Wavefront OBJ surfaces, read with numpy (vectorised: one pass over the bytes, no Python work
per face), for meshes of millions of faces.

What is read, per the format: ``v x y z [w | r g b]`` (the first three numbers), and ``f``
faces whose corners are ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` with positive (1-based) or
negative (relative: ``-1`` is the last vertex defined so far) indices; a polygon of n > 3
corners is fan-triangulated (``c0 ci ci+1``). Every object and group (``o``, ``g``) is merged
into one surface, as OBJ indices are global to the file. Comments (``#`` to the end of the
line), a backslash continuing a line, CRLF and CR line ends, leading blanks and a UTF-8
byte-order mark are handled; ``vt``, ``vn``, ``vp``, ``l``, ``p``, ``o``, ``g``, ``s``,
``usemtl``, ``mtllib`` and every other statement are ignored.

A malformed file is one line naming the file and the line: an index of 0 or out of range, a
face of fewer than 3 corners, a non-numeric value, a vertex with fewer than 3 coordinates.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import JaxcathError

__all__ = ["parse_obj"]

_NL, _SPACE, _TAB, _CR, _SLASH = 10, 32, 9, 13, 47
_AGAIN = "export the mesh again"


def _is_blank(a: np.ndarray) -> np.ndarray:
    return (a == _SPACE) | (a == _TAB) | (a == _NL) | (a == _CR) | (a == 11) | (a == 12)


def _join_continued(data: bytes) -> tuple[bytes, np.ndarray | None]:
    """``data`` with backslash-continued lines joined, and each remaining line's number in the
    file (None when nothing was joined: line k is line k + 1). Only files that continue lines
    take this (per-line) path."""
    if b"\\\n" not in data and b"\\\r\n" not in data:
        return data, None
    out, numbers, pending, first = [], [], [], 0
    for k, line in enumerate(data.split(b"\n")):
        body = line[:-1] if line.endswith(b"\r") else line
        if not pending:
            first = k + 1
        if body.endswith(b"\\"):
            pending.append(body[:-1] + b" ")
            continue
        out.append(b"".join(pending) + line)
        numbers.append(first)
        pending = []
    if pending:
        out.append(b"".join(pending))
        numbers.append(first)
    return b"\n".join(out), np.asarray(numbers, np.int64)


def _lines_of(buf: np.ndarray, lengths: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """The bytes of the ``selected`` lines (``lengths``: every line's length, newline included;
    together they cover ``buf``), each line's first (keyword) byte blanked: one buffer, one line
    per selected line."""
    out = buf[: int(lengths.sum())][np.repeat(selected, lengths)]  # a copy
    kept = lengths[selected]
    out[np.cumsum(kept) - kept] = _SPACE
    return out


def _per_line(starts_mask: np.ndarray, nl: np.ndarray) -> np.ndarray:
    """How many ``starts_mask`` bytes each line (ending at newline positions ``nl``) holds."""
    return np.add.reduceat(starts_mask.view(np.uint8), np.concatenate([[0], nl[:-1] + 1]), dtype=np.int64)


def _token_starts(sep: np.ndarray) -> np.ndarray:
    """Where a token (a run of bytes outside ``sep``) begins."""
    return ~sep & np.concatenate([[True], sep[:-1]])


def _first_bad(text: bytes, convert, numbers: np.ndarray) -> int:
    """The file line number of the first line of ``text`` whose numbers ``convert`` rejects
    (the slow path, taken only once a line is known to be bad)."""
    for k, line in enumerate(text.split(b"\n")[: len(numbers)]):
        try:
            [convert(t) for t in line.replace(b"/", b" ").split()]
        except ValueError:
            return int(numbers[k])
    return int(numbers[0])


def parse_obj(data: bytes, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 (0-based) of an OBJ file's bytes.

    Raises a one-line :class:`~jaxcath.errors.JaxcathError` naming ``name`` (and the line, for
    a malformed statement).
    """
    if b"\0" in data:
        raise JaxcathError(f"{name}: is not a text OBJ file (it holds binary data); export the mesh as OBJ again")
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark (some Windows exporters)
        data = data[3:]
    if b"\n" not in data and b"\r" in data:  # classic Mac line ends
        data = data.replace(b"\r", b"\n")
    data, numbers = _join_continued(data)
    if not data.endswith(b"\n"):
        data += b"\n"
    buf, nl, starts = _line_table(data)
    if np.isin(buf[starts], (_SPACE, _TAB)).any():  # indented statements: the line count stays
        buf, nl, starts = _line_table(re.sub(rb"(?m)^[ \t]+", b"", data))
    if numbers is None:
        numbers = np.arange(1, len(starts) + 1)
    first, second = buf[starts], buf[starts + 1]
    follows = _is_blank(second)
    is_v = (first == ord("v")) & follows
    is_f = (first == ord("f")) & follows
    lengths = nl + 1 - starts
    vl, fl = np.flatnonzero(is_v), np.flatnonzero(is_f)
    if not len(vl):
        raise JaxcathError(
            f"{name}: contains no mesh geometry (no 'v' vertex lines in this OBJ file); check that "
            f"it is a surface mesh and {_AGAIN}"
        )
    vertices = _vertices(_lines_of(buf, lengths, is_v), numbers[vl], name)
    if not len(fl):
        return vertices, np.zeros((0, 3), np.int64)
    n_defined = np.cumsum(is_v)[fl]  # vertices defined before each face line
    return vertices, _faces(_lines_of(buf, lengths, is_f), numbers[fl], n_defined, len(vertices), name)


def _line_table(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``data`` (ending with a newline) as bytes with one spare byte after the last line, its
    newline positions and its line starts."""
    buf = np.frombuffer(data + b"\n", np.uint8)
    nl = np.flatnonzero(buf[:-1] == _NL)
    return buf, nl, np.concatenate([[0], nl[:-1] + 1])


def _strip_comments(text: bytes) -> bytes:
    return re.sub(rb"#[^\n]*", b"", text) if b"#" in text else text


def _vertices(lines: np.ndarray, numbers, name) -> np.ndarray:
    text = _strip_comments(lines.tobytes())
    b = np.frombuffer(text, np.uint8)
    nl = np.flatnonzero(b == _NL)
    counts = _per_line(_token_starts(_is_blank(b)), nl)
    try:
        values = np.fromstring(text, dtype=np.float64, sep=" ")
    except ValueError:
        values = None
    if values is None or len(values) != counts.sum():
        raise JaxcathError(
            f"{name}: line {_first_bad(text, float, numbers)}: a vertex coordinate is not a number; {_AGAIN}"
        )
    short = np.flatnonzero(counts < 3)
    if len(short):
        k = short[0]
        raise JaxcathError(
            f"{name}: line {numbers[k]}: a vertex needs 3 coordinates (x y z), this one has {counts[k]}; {_AGAIN}"
        )
    at = np.cumsum(counts) - counts
    return values[at[:, None] + np.arange(3)]


def _faces(lines: np.ndarray, numbers, n_defined, n_vertices, name) -> np.ndarray:
    """Fan-triangulated, 0-based faces; ``n_defined[i]`` vertices precede face line i."""
    text = _strip_comments(lines.tobytes())
    b = np.frombuffer(text, np.uint8)
    nl = np.flatnonzero(b == _NL)
    blank = _is_blank(b)
    slash = b == _SLASH
    prev_blank = np.concatenate([[True], blank[:-1]])
    if (slash & prev_blank).any():  # a corner without its vertex index ("/2/3")
        line = int(np.searchsorted(nl, np.flatnonzero(slash & prev_blank)[0]))
        raise JaxcathError(f"{name}: line {numbers[line]}: a face corner has no vertex index; {_AGAIN}")
    number_start = _token_starts(blank | slash)
    corner = prev_blank[number_start]  # which numbers are a corner's vertex index (not vt, vn)
    counts = _per_line(number_start & prev_blank, nl)
    try:
        values = np.fromstring(text.replace(b"/", b" "), dtype=np.int64, sep=" ")
    except ValueError:
        values = None
    if values is None or len(values) != len(corner):
        raise JaxcathError(f"{name}: line {_first_bad(text, int, numbers)}: a face index is not an integer; {_AGAIN}")
    idx = values[corner]
    few = np.flatnonzero(counts < 3)
    if len(few):
        k = few[0]
        raise JaxcathError(
            f"{name}: line {numbers[k]}: a face needs at least 3 corners, this one has {counts[k]}; {_AGAIN}"
        )
    defined = np.repeat(n_defined, counts)
    absolute = np.where(idx > 0, idx - 1, defined + idx)
    bad = (idx == 0) | (absolute < 0) | (absolute >= n_vertices)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        line = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        why = (
            "OBJ indices start at 1 (or count back from -1)"
            if idx[k] == 0
            else f"{int(defined[k])} vertices are defined before this line"
            if idx[k] < 0
            else f"the file has {n_vertices} vertices"
        )
        raise JaxcathError(f"{name}: line {numbers[line]}: face index {int(idx[k])} is out of range ({why}); {_AGAIN}")
    n_tri = counts - 2
    at = np.repeat(np.cumsum(counts) - counts, n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    return np.stack([absolute[at], absolute[at + k + 1], absolute[at + k + 2]], axis=1)
