"""A narrow-band signed distance field of the aorta wall, built on the host, sampled in JAX.

:func:`build_sdf` fills a regular grid over the aorta's bounding box with the signed distance
to the wall surface (its triangles), negative inside. Only the voxels within a band around the
wall get the exact distance; farther out the field is the Euclidean distance transform of the
inside/outside mask, which is all a catheter that strays that far needs (a gradient that
points back to the wall). The band is what makes the build cheap: an exact distance at every
voxel costs about ten times as much (``benchmarks/README.md``).

:func:`sample_sdf` interpolates the grid trilinearly in JAX, and :func:`sdf_penetration` is
the differentiable surrogate of eq. (10) built on it: ``sum max(sdf, 0)^2`` over a posed
catheter mesh's vertices, or a softplus version of it. Eq. (10) as the sweep computes it
(:mod:`jaxcath.study.penetration`) measures to the nearest aorta-mesh *vertex*; the field
measures to the *surface*, so it reads a little less (by up to about half an edge length of
the aorta mesh per vertex). Vertices past the band read a little more (the distance transform
overestimates by up to a voxel there), and past the grid's edge they are clamped to it.
"""

from __future__ import annotations

from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

from ..meshes.scene import AortaScene, o3d_tensor

__all__ = ["SdfGrid", "build_sdf", "inside_voxels", "sample_sdf", "sdf_penetration"]


class SdfGrid(NamedTuple):
    """A signed distance field on a regular grid (host side, numpy).

    Attributes
    ----------
    origin : (3,) float64, mm
        Centre of voxel (0, 0, 0); voxel (i, j, k) is centred at ``origin + spacing * (i, j, k)``.
    spacing : float, mm
        Voxel edge length (the same along all three axes).
    values : (nx, ny, nz) float32, mm
        Signed distance to the wall surface: negative inside (-0.0 on a voxel centre that lies
        on the wall and is counted inside), positive outside. Exact (to the triangles) where
        the distance transform of the inside/outside mask is at most ``band_mm``: every voxel
        within ``band_mm - spacing`` of a smooth wall (``band_mm - sqrt(3) spacing`` next to
        a sharp edge). Elsewhere that distance transform, at least ``band_mm`` in magnitude.
    band_mm : float, mm
        Half-width of the band of exact distances.
    """

    origin: np.ndarray
    spacing: float
    values: np.ndarray
    band_mm: float


def build_sdf(
    vertices: np.ndarray,
    faces: np.ndarray,
    spacing_mm: float = 1.0,
    band_mm: float = 6.0,
    margin_mm: float | None = None,
    end_faces: np.ndarray | None = None,
) -> SdfGrid:
    """Narrow-band signed distance to a closed triangle surface, on a regular grid (host).

    1. Inside/outside of every voxel centre by ray casting (:meth:`AortaScene.outside`: Open3D
       ``compute_occupancy``, a majority vote over 3 rays), see :func:`inside_voxels`.
    2. SciPy's Euclidean distance transform of the inside mask and of its complement: for
       every voxel, the distance ``e`` to the nearest voxel centre on the other side. The wall
       crosses the segment between the two, so the true distance is at most ``e``; it is more
       than about ``e - spacing_mm`` on a wall curved gently at the grid's scale, and more than
       ``e - sqrt(3) spacing_mm`` next to a sharp edge.
    3. Voxels with ``e <= band_mm`` get the exact distance to the triangles (Open3D
       ``compute_distance``), signed by step 1; the others ``e`` (signed), clipped to at least
       ``band_mm`` in magnitude, so the field keeps growing away from the wall. (The exact
       distance is at most ``e``, so the field is monotone across the band's edge.)
    4. Past a vessel end (``end_faces``): an outside voxel of the band whose nearest triangle is
       an end face gets the negated distance, as if inside, since caps are not walls (eq. 10
       counts no penetration there either). Beyond the band the field stays positive: a
       catheter more than ``band_mm`` past an end is still penalised.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        A closed (watertight) surface; inside/outside is undefined otherwise.
    spacing_mm : float, mm
        Voxel edge length.
    band_mm : float, mm
        Half-width of the band around the wall with exact distances.
    end_faces : (k,) int, optional
        Faces that close the vessel's ends (:attr:`jaxcath.anatomy.aorta.Aorta.end_faces`).
    margin_mm : float, mm, optional
        How far the grid extends past the surface's bounding box on every side (at least 0);
        default ``band_mm + 2 * spacing_mm``. Points beyond the grid are clamped to its edge when
        sampled, so the margin bounds how far outside a penetration is measured faithfully.

    Returns
    -------
    SdfGrid
    """
    from scipy import ndimage

    margin = band_mm + 2.0 * spacing_mm if margin_mm is None else float(margin_mm)
    if not (spacing_mm > 0 and band_mm >= 0 and margin >= 0):
        raise ValueError(
            f"build_sdf needs spacing_mm > 0, band_mm >= 0 and margin_mm >= 0, got {spacing_mm}, {band_mm}, {margin}"
        )
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    lo, hi = v.min(axis=0) - margin, v.max(axis=0) + margin
    shape = tuple(int(n) for n in np.ceil((hi - lo) / spacing_mm).astype(int) + 1)
    centres = np.empty(shape + (3,), np.float32)
    for k in range(3):
        axis = (lo[k] + spacing_mm * np.arange(shape[k])).astype(np.float32)
        centres[..., k] = axis.reshape([-1 if a == k else 1 for a in range(3)])

    scene = AortaScene(v, f, end_faces)
    inside = inside_voxels(scene, centres, v, f, lo, spacing_mm)
    # distance (in voxels) to the nearest voxel centre on the other side of the wall; each
    # transform is 0 on the voxels it does not measure. The inside one only needs the inside
    # voxels' bounding box and a layer of outside voxels around it.
    # scipy ships no type stubs and the checker infers a union from its source: these calls
    # (distances only) return one float64 array
    e = cast(np.ndarray, ndimage.distance_transform_edt(~inside))
    if inside.any():
        box = tuple(
            slice(max(int(ix[0]) - 1, 0), int(ix[-1]) + 2)
            for ix in (np.flatnonzero(inside.any(axis=axes)) for axes in ((1, 2), (0, 2), (0, 1)))
        )
        e[box] += cast(np.ndarray, ndimage.distance_transform_edt(inside[box]))
    e = e.astype(np.float32) * np.float32(spacing_mm)
    near = e <= band_mm
    values = np.maximum(e, np.float32(band_mm))
    pts = o3d_tensor(np.ascontiguousarray(centres[near]))
    values[near] = scene.scene.compute_distance(pts).numpy()
    values[inside] *= -1.0
    out = near & ~inside
    past = scene.past_end(centres[out].astype(np.float64))  # all False without end faces
    if past.any():
        vals = values[out]
        vals[past] *= -1.0
        values[out] = vals
    return SdfGrid(origin=lo, spacing=float(spacing_mm), values=values, band_mm=float(band_mm))


def inside_voxels(
    scene: AortaScene,
    centres: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    spacing: float,
    stride: int = 4,
) -> np.ndarray:
    """Which voxel centres of a regular grid lie inside the surface (host).

    The same answer as :meth:`AortaScene.outside` at every voxel, ray-casting only a shell
    around the wall. A voxel is in the shell when it lies within ``spacing / 2 + L / sqrt(3)``
    of a mesh vertex (L the longest edge; every point of a triangle is within ``L / sqrt(3)``
    of one of its corners), so every voxel outside it is more than ``spacing / 2`` from the
    wall, and no grid segment between two such neighbours crosses the wall: each connected
    component of them is all inside or all outside. A component takes the 3-ray vote of its
    voxels on a sub-grid (every ``stride``-th along each axis) where that vote is unanimous;
    the shell, and any component that is not unanimous or has no voxel on the sub-grid, is
    ray-cast voxel by voxel.

    Parameters
    ----------
    scene : AortaScene
        Of the surface (vertices, faces).
    centres : (nx, ny, nz, 3) float32, mm
        Voxel centres, ``origin + spacing * (i, j, k)``; the grid must contain every vertex.
    vertices : (V, 3) float, mm
    faces : (F, 3) int
    origin : (3,) float, mm
    spacing : float, mm
    stride : int
        Sub-grid step for the components' votes.

    Returns
    -------
    (nx, ny, nz) bool
    """
    from scipy import ndimage

    shape = centres.shape[:3]
    longest = np.sqrt(np.max(np.sum((vertices[faces] - vertices[np.roll(faces, 1, axis=1)]) ** 2, axis=2)))
    k = int(np.ceil((spacing / 2 + longest / np.sqrt(3.0)) / spacing + 0.5))  # + rounding to a voxel
    idx = np.clip(np.rint((vertices - origin) / spacing).astype(np.int64), 0, np.array(shape) - 1)
    shell = np.zeros(shape, np.uint8)
    shell[idx[:, 0], idx[:, 1], idx[:, 2]] = 1
    for axis in range(3):  # a (2k+1)^3 cube around every vertex's voxel
        shell = ndimage.maximum_filter1d(shell, 2 * k + 1, axis=axis)
    shell = shell.astype(bool)
    # 6-connected components off the shell; scipy has no stubs, so say what label returns
    label, n = cast("tuple[np.ndarray, int]", ndimage.label(~shell))
    sub = label[::stride, ::stride, ::stride]
    on = sub > 0
    votes = np.bincount(sub[on], weights=scene.outside(centres[::stride, ::stride, ::stride][on]), minlength=n + 1)
    count = np.bincount(sub[on], minlength=n + 1)
    unanimous = (count > 0) & ((votes == 0) | (votes == count))
    outside = (votes > 0)[label]
    todo = shell | ~unanimous[label]
    outside[todo] = scene.outside(centres[todo])
    return ~outside


def _corners(grid_values, origin, spacing, points):
    """Clamped grid coordinates of points: lower corner indices (..., 3) int32 and fractions."""
    dtype = points.dtype
    shape = grid_values.shape
    g = (points - jnp.asarray(origin, dtype)) / jnp.asarray(spacing, dtype)
    g = jnp.clip(g, 0.0, jnp.asarray(shape, dtype) - 1)
    i0 = jnp.clip(jnp.floor(g).astype(jnp.int32), 0, jnp.asarray(shape, jnp.int32) - 2)
    return i0, g - i0.astype(dtype)


def sample_sdf(grid_values, origin, spacing, points):
    """Trilinear interpolation of a grid at points (JAX; pure, jit- and vmap-able).

    Parameters
    ----------
    grid_values : (nx, ny, nz) jax array, mm
        :attr:`SdfGrid.values` (every axis at least 2 long).
    origin : (3,) float, mm
        Centre of voxel (0, 0, 0).
    spacing : float, mm
    points : (..., 3) float jax array, mm
        Points beyond the grid are clamped to its edge (zero gradient across it).

    Returns
    -------
    (...) jax array, mm, in the points' dtype (the grid is cast to it).
    """
    points = jnp.asarray(points)
    dtype = points.dtype
    values = jnp.asarray(grid_values).astype(dtype)
    i0, f = _corners(values, origin, spacing, points)
    flat = values.reshape(-1)
    ny, nz = values.shape[1], values.shape[2]
    base = (i0[..., 0] * ny + i0[..., 1]) * nz + i0[..., 2]
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    acc = jnp.zeros(points.shape[:-1], dtype)
    for dx in (0, 1):
        wx = fx if dx else 1 - fx
        for dy in (0, 1):
            wxy = wx * (fy if dy else 1 - fy)
            for dz in (0, 1):
                w = wxy * (fz if dz else 1 - fz)
                acc = acc + w * flat[base + (dx * ny + dy) * nz + dz]
    return acc


def sdf_penetration(grid_values, origin, spacing, points, mask, sharpness=None):
    """Differentiable eq. (10) surrogate for posed catheter meshes (JAX).

    ``sum over masked points of max(sdf, 0)^2`` with ``sharpness`` None; with a sharpness k
    the smooth ``sum softplus(k * sdf)^2 / k^2``, which is positive everywhere and approaches
    the hard form as k grows (by at most ``(log 2 / k)^2`` per point deep inside).

    Parameters
    ----------
    grid_values, origin, spacing
        The grid, as in :func:`sample_sdf`.
    points : (..., V, 3) float jax array, mm
        Vertices of one posed mesh (V, 3), or of a batch of them.
    mask : (..., V) bool
        Real (unpadded) vertices; the others add nothing and get a zero gradient, whatever
        their coordinates.
    sharpness : float, 1/mm, optional

    Returns
    -------
    (...) jax array, mm^2, in the points' dtype.
    """
    points = jnp.asarray(points)
    mask = jnp.asarray(mask, bool)
    dtype = points.dtype
    safe = jnp.where(mask[..., None], points, jnp.asarray(origin, dtype))
    sdf = sample_sdf(grid_values, origin, spacing, safe)
    if sharpness is None:
        term = jnp.maximum(sdf, 0.0) ** 2
    else:
        k = jnp.asarray(sharpness, dtype)
        term = (jax.nn.softplus(k * sdf) / k) ** 2
    return jnp.sum(jnp.where(mask, term, jnp.zeros((), dtype)), axis=-1)
