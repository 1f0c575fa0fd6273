"""Eq. (10): penetration of the catheter mesh into the aorta wall (host side).

For each problem, every catheter-mesh vertex that lies outside the aorta adds its squared
distance to the nearest aorta-mesh vertex. Inside/outside is decided by ray casting on the
watertight aorta surface (Open3D ``RaycastingScene.compute_occupancy``); the nearest vertex
by a k-d tree (SciPy ``cKDTree``). Vertices are posed in JAX and handed over in chunks, so
memory stays bounded.

:func:`smooth_penetration` is a differentiable surrogate for sensitivity studies: a signed-
distance grid sampled trilinearly in JAX, with a softplus instead of the hard outside test.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..catheter.design import DesignBatch
from ..catheter.mesh import MeshBatch, pose_mesh
from ..fit.objective import pairwise_sq
from ..meshes.scene import AortaScene

__all__ = ["pose_and_screen", "penetrate", "sdf_grid", "sample_grid", "smooth_penetration"]


def sdf_grid(scene: AortaScene, spacing_mm: float = 1.0, margin_mm: float = 5.0):
    """Signed distance to the aorta's vertices on a regular grid (negative inside).

    Returns
    -------
    origin : (3,) float, mm
    spacing : float, mm
    values : (nx, ny, nz) float, mm
    """
    lo = scene.vertices.min(axis=0) - margin_mm
    hi = scene.vertices.max(axis=0) + margin_mm
    axes = [np.arange(lo[k], hi[k] + spacing_mm, spacing_mm) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    dist = np.sqrt(scene.nearest_sq(grid))
    sign = np.where(scene.outside(grid), 1.0, -1.0)
    return lo, spacing_mm, (sign * dist).reshape(tuple(len(a) for a in axes))


def sample_grid(points, origin, spacing, values):
    """Trilinear interpolation (JAX) of a grid from :func:`sdf_grid` at points (..., 3) mm.

    Points outside the grid are clamped to its edge.
    """
    import jax.numpy as jnp

    values = jnp.asarray(values, points.dtype)
    g = (points - jnp.asarray(origin, points.dtype)) / spacing
    g = jnp.clip(g, 0.0, jnp.array(values.shape, points.dtype) - 1 - 1e-4)
    i0 = jnp.floor(g).astype(jnp.int32)
    f = g - i0.astype(g.dtype)
    acc = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                wgt = ((f[..., 0] if dx else 1 - f[..., 0]) * (f[..., 1] if dy else 1 - f[..., 1])
                       * (f[..., 2] if dz else 1 - f[..., 2]))
                acc = acc + wgt * values[i0[..., 0] + dx, i0[..., 1] + dy, i0[..., 2] + dz]
    return acc


def smooth_penetration(points, origin, spacing, values, sharpness: float = 4.0):
    """Differentiable eq. (10) surrogate: ``sum softplus(k * sdf)^2 / k^2`` over points.

    Parameters
    ----------
    points : (n, 3) jax array, mm
    origin, spacing, values : from :func:`sdf_grid` (values as a jax array)
    sharpness : float, 1/mm
        Large values approach ``sum max(sdf, 0)^2``. Points outside the grid are clamped to
        its edge (no outward gradient there).
    """
    import jax
    import jax.numpy as jnp

    sdf = sample_grid(points, origin, spacing, values)
    return jnp.sum(jax.nn.softplus(sharpness * sdf) ** 2) / sharpness**2


@jax.jit
def pose_and_screen(q, origin, w, part_length, part_actuator, ring_part, ring_s, ring, radial, ring_radius,
                     centerline, r_in):
    """Posed meshes (B, V, 3) and, per vertex, whether it is certainly inside the aorta: its
    ring lies within a ball around a centre-line point that is free of the wall (radius r_in)."""

    def one(q, o, w, pl, pa, rp, rs, rg, rad, rr):
        verts, centres = pose_mesh(q, o, w, pl, pa, rp, rs, rg, rad)
        d = jnp.sqrt(pairwise_sq(centres, centerline))
        sure = jnp.any(d + rr[:, None] < r_in[None, :] - 1e-3, axis=1)
        return verts, sure[rg]

    return jax.vmap(one)(q, origin, w, part_length, part_actuator, ring_part, ring_s, ring, radial, ring_radius)


def penetrate(cfg, scene: AortaScene, meshes: MeshBatch, batch: DesignBatch, c, origin, best, dtype,
              centerline):
    """Eq. (10) per problem: pose meshes in JAX in fixed-size chunks, test them on the host.

    ``c`` (N,) configurations, ``origin`` (N, 3) mm proximal ends, ``best`` anything with ``q``
    (N, 4) and ``w`` (N, K, 2) (a :class:`~jaxcath.fit.solution.LaneResult`); returns the
    penetration (N,) mm^2 and the vertices outside (N,).

    Vertices that a conservative screen proves inside skip the ray casting; the result is the
    same as testing every vertex (checked in the tests)."""
    N = len(c)
    V = meshes.part.shape[1]
    B = max(1, min(N, cfg.penetration.chunk_vertices // V))
    pen = np.zeros(N)
    n_out = np.zeros(N, np.int64)
    arr = lambda a, t=dtype: jnp.asarray(a, t)
    cl = arr(centerline)
    r_in = arr(scene.inscribed_radius(centerline))
    for start in range(0, N, B):
        idx = np.arange(start, min(start + B, N))
        padded = np.concatenate([idx, np.full(B - len(idx), idx[0])])
        cc = c[padded]
        verts, sure = pose_and_screen(
            arr(best.q[padded]), arr(origin[padded]), arr(best.w[padded]),
            arr(batch.part_length[cc]), arr(batch.part_actuator[cc], jnp.int32),
            arr(meshes.ring_part[cc], jnp.int32), arr(meshes.ring_s[cc]), arr(meshes.ring[cc], jnp.int32),
            arr(meshes.radial[cc]), arr(meshes.ring_radius[cc]), cl, r_in)
        n = len(idx)
        p, k = scene.penetration(np.asarray(verts)[:n], meshes.mask[c[idx]], np.asarray(sure)[:n])
        pen[idx], n_out[idx] = p, k
    return pen, n_out
