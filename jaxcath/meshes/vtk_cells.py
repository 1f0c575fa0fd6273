"""VTK cell lists turned into triangles and polylines (shared by the .vtp and .vtk readers).

A VTK cell list is a flat connectivity array plus, for every cell, where it ends (XML
``offsets``, legacy 5.x ``OFFSETS``) or how many points it has (legacy count-prefixed
layout, decoded in :mod:`jaxcath.meshes.vtk_legacy`). Polygons are fan-triangulated and triangle
strips unrolled, keeping the cell order.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["cells_from_offsets", "fan_triangles", "strip_triangles", "split_cells"]

CellGroups = list[tuple[np.ndarray, np.ndarray]]


def cells_from_offsets(conn: np.ndarray, offsets: np.ndarray) -> CellGroups:
    """Split a (connectivity, end-offsets) cell list into per-size groups.

    Parameters
    ----------
    conn : (N,) int
        Point indices of all cells, one after the other.
    offsets : (C,) int
        End position of each cell in ``conn``.

    Returns
    -------
    list of ((n_k,) int64 cell numbers, (n_k, k) int64 cells)
        One entry per cell size k, in increasing k.

    Raises
    ------
    ValueError
        Decreasing offsets, or offsets past the end of ``conn``.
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


def split_cells(conn: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """The cells of a (connectivity (N,), end-offsets (C,)) list as C arrays (n_i,), e.g.
    the polylines of a ``Lines`` section."""
    starts = np.concatenate([[0], offsets[:-1]])
    return [conn[a:b] for a, b in zip(starts, offsets)]


def _triangulate(cells: CellGroups, corners: Callable[[np.ndarray, int], np.ndarray]) -> np.ndarray:
    """Triangles (F, 3) int64 of per-size cell groups, in cell order.

    ``corners(c, k)`` maps the cells (n, k) of one size k >= 3 to their k - 2 triangles
    each, (n, k - 2, 3); groups with k < 3 are ignored.
    """
    out, keys = [np.zeros((0, 3), np.int64)], [np.zeros(0, np.int64)]
    for ids, c in cells:
        if c.ndim != 2 or c.shape[1] < 3 or len(c) == 0:
            continue
        k = c.shape[1]
        out.append(corners(c, k).reshape(-1, 3))
        keys.append(np.repeat(ids, k - 2))
    order = np.argsort(np.concatenate(keys), kind="stable")
    return np.concatenate(out).astype(np.int64)[order]


def _fan_corners(c: np.ndarray, k: int) -> np.ndarray:
    j = np.arange(1, k - 1)
    return np.stack([np.repeat(c[:, :1], k - 2, 1), c[:, j], c[:, j + 1]], axis=-1)


def _strip_corners(c: np.ndarray, k: int) -> np.ndarray:
    i = np.arange(k - 2)
    a, b, d = c[:, i], c[:, i + 1], c[:, i + 2]
    odd = (i % 2 == 1)[None, :]
    return np.stack([np.where(odd, b, a), np.where(odd, a, b), d], axis=-1)


def fan_triangles(cells: CellGroups) -> np.ndarray:
    """Fan-triangulate polygons.

    Parameters
    ----------
    cells : list of ((n_k,) int, (n_k, k) int)
        Cell numbers and polygons, grouped by corner count k (k < 3 is ignored), as from
        :func:`cells_from_offsets`.

    Returns
    -------
    faces : (F, 3) int64
        Triangles (p0, p_j, p_j+1), j = 1..k-2, in cell order; a convex or star-shaped
        polygon stays valid.
    """
    return _triangulate(cells, _fan_corners)


def strip_triangles(cells: CellGroups) -> np.ndarray:
    """Unroll triangle strips.

    Parameters
    ----------
    cells : list of ((n_k,) int, (n_k, k) int)
        Cell numbers and strips, grouped as in :func:`fan_triangles`.

    Returns
    -------
    faces : (F, 3) int64
        The k - 2 triangles of each strip, in strip order; alternate ones are flipped so each
        strip keeps one orientation.
    """
    return _triangulate(cells, _strip_corners)
