"""Eq. (10): penetration of the catheter mesh into the aorta wall (host side).

For each problem, every catheter-mesh vertex that lies outside the aorta adds its squared
distance to the nearest aorta-mesh vertex. Inside/outside is decided by ray casting on the
watertight aorta surface (Open3D ``RaycastingScene.compute_occupancy``); the nearest vertex
by a k-d tree (SciPy ``cKDTree``). Vertices are posed in JAX and handed over in chunks, so
memory stays bounded.

A differentiable surrogate (a signed distance field of the wall, sampled in JAX) is in
:mod:`jaxcath.fields.sdf`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..catheter.design import DesignBatch
from ..catheter.mesh import MeshBatch, pose_mesh
from ..config import PenetrationConfig
from ..fit.objective import pairwise_sq
from ..meshes.scene import AortaScene, Penetration

__all__ = ["Poses", "MeshRows", "Screen", "pose_and_screen", "pose_and_candidates", "posed_candidates", "penetrate"]


class Poses(NamedTuple):
    """B problems' poses (jax): ``q`` (B, 4), ``origin`` (B, 3) mm, ``w`` (B, K, 2) 1/mm,
    ``part_length`` (B, P) mm, ``part_actuator`` (B, P) int32 (their configurations' rows)."""

    q: jax.Array
    origin: jax.Array
    w: jax.Array
    part_length: jax.Array
    part_actuator: jax.Array


class MeshRows(NamedTuple):
    """Catheter-mesh rows (jax; one per problem, or the templates, :class:`MeshBatch`'s
    fields): ``ring_part`` (., R) int32, ``ring_s`` (., R), ``ring`` (., V) int32, ``radial``
    (., V, 2) mm, ``ring_radius`` (., R) mm, ``mask`` (., V) bool the real vertices."""

    ring_part: jax.Array
    ring_s: jax.Array
    ring: jax.Array
    radial: jax.Array
    ring_radius: jax.Array
    mask: jax.Array

    @classmethod
    def take(cls, meshes, rows: np.ndarray, dtype) -> MeshRows:
        """Rows ``rows`` (n,) int of a :class:`~jaxcath.catheter.mesh.MeshBatch` on the device:
        the integer fields int32, the lengths in ``dtype``."""
        arr = lambda a, t=dtype: jnp.asarray(a, t)
        return cls(
            arr(meshes.ring_part[rows], jnp.int32),
            arr(meshes.ring_s[rows]),
            arr(meshes.ring[rows], jnp.int32),
            arr(meshes.radial[rows]),
            arr(meshes.ring_radius[rows]),
            jnp.asarray(meshes.mask[rows]),
        )


class Screen(NamedTuple):
    """The conservative inside test's data (jax): ``centerline`` (M, 3) mm and ``r_in`` (M,) mm
    the radius of the wall-free ball around each of its points."""

    centerline: jax.Array
    r_in: jax.Array


@jax.jit
def pose_and_screen(poses: Poses, meshes: MeshRows, screen: Screen):
    """Posed meshes (B, V, 3) and, per vertex, whether it is certainly inside the aorta: its
    ring lies within a ball around a centre-line point that is free of the wall (radius r_in).
    ``meshes`` holds one row per problem."""

    def one(p: Poses, m: MeshRows):
        verts, centres = pose_mesh(
            p.q, p.origin, p.w, p.part_length, p.part_actuator, m.ring_part, m.ring_s, m.ring, m.radial
        )
        d = jnp.sqrt(pairwise_sq(centres, screen.centerline))
        sure = jnp.any(d + m.ring_radius[:, None] < screen.r_in[None, :] - 1e-3, axis=1)
        return verts, sure[m.ring]

    return jax.vmap(one)(poses, meshes)


@jax.jit
def pose_and_candidates(poses: Poses, mc, templates: MeshRows, screen: Screen):
    """:func:`pose_and_screen` of B problems whose meshes are rows ``mc`` (B,) of the
    ``templates`` (C rows: gathered here, so the host sends each template once, not once per
    problem), and what the host needs of it: the posed meshes (B, V, 3), the vertices to
    ray-cast (B, V) (real, finite and not proven inside) and which meshes have a non-finite
    real vertex (B,). Formed here, fused into the posing, these spare the host passes over
    every vertex: the screen leaves about 3% of them."""
    meshes = jax.tree.map(lambda x: x[mc], templates)
    verts, sure = pose_and_screen(poses, meshes, screen)
    finite = jnp.all(jnp.isfinite(verts), axis=-1)
    m = meshes.mask
    return verts, m & finite & ~sure, jnp.any(m & ~finite, axis=-1)


def posed_candidates(
    penetration: PenetrationConfig,
    scene: AortaScene,
    meshes: MeshBatch,
    batch: DesignBatch,
    c,
    origin,
    q,
    w,
    dtype,
    centerline,
    mesh_index=None,
):
    """Pose N problems' meshes in JAX in fixed-size chunks and yield, per chunk, what the host
    tests: ``idx`` (n,) the chunk's problems, ``points`` (m, 3) mm its ray-cast candidates in
    vertex order, ``rows`` (m,) each candidate's problem (0..n-1) and ``bad`` (n,) the meshes
    with a non-finite real vertex. Every other real vertex is proven inside.

    ``c`` (N,) configurations, ``origin`` (N, 3) mm proximal ends, ``q`` (N, 4), ``w`` (N, K, 2);
    ``mesh_index`` (N,) are the problems' rows of ``meshes`` where those hold only some
    configurations (default ``c``)."""
    N = len(c)
    mi = np.asarray(c if mesh_index is None else mesh_index)
    V = meshes.part.shape[1]
    B = max(1, penetration.chunk_vertices // V)  # not min(N, ...): one program for any sweep size
    arr = lambda a, t=dtype: jnp.asarray(a, t)
    screen = Screen(arr(centerline), arr(scene.inscribed_radius(centerline)))
    # the templates on the device once, their rows padded to a multiple of 64 (one program for
    # any block); each chunk then sends only its problems' indices and poses
    Cm = meshes.part.shape[0]
    rows = np.concatenate([np.arange(Cm), np.zeros(-Cm % 64, np.int64)])
    templates = MeshRows.take(meshes, rows, dtype)
    for start in range(0, N, B):
        idx = np.arange(start, min(start + B, N))
        padded = np.concatenate([idx, np.full(B - len(idx), idx[0])])
        cc, mc = c[padded], mi[padded]
        poses = Poses(
            arr(q[padded]),
            arr(origin[padded]),
            arr(w[padded]),
            arr(batch.part_length[cc]),
            arr(batch.part_actuator[cc], jnp.int32),
        )
        verts, cand, bad = pose_and_candidates(poses, jnp.asarray(mc, jnp.int32), templates, screen)
        n = len(idx)
        flat = np.flatnonzero(np.asarray(cand)[:n])  # the candidates, in vertex order
        yield idx, np.asarray(verts).reshape(-1, 3)[flat], flat // V, np.asarray(bad)[:n]


def penetrate(
    penetration: PenetrationConfig,
    scene: AortaScene,
    meshes: MeshBatch,
    batch: DesignBatch,
    c,
    origin,
    best,
    dtype,
    centerline,
    mesh_index=None,
):
    """Eq. (10) per problem: meshes posed in JAX (:func:`posed_candidates`), tested on the host.

    ``c`` (N,) configurations, ``origin`` (N, 3) mm proximal ends, ``best`` anything with ``q``
    (N, 4) and ``w`` (N, K, 2) (a :class:`~jaxcath.fit.solution.LaneResult`); returns the
    :class:`~jaxcath.meshes.scene.Penetration`: the penetration (N,) mm^2, the vertices outside
    the wall (N,) and those past a vessel end (N,). ``mesh_index`` (N,) are the problems'
    rows of ``meshes`` where those hold only some configurations (default ``c``).

    Vertices that a conservative screen proves inside skip the ray casting; the result is the
    same as testing every vertex (checked in the tests)."""
    N = len(c)
    pen = np.zeros(N)
    n_out = np.zeros(N, np.int64)
    n_past = np.zeros(N, np.int64)
    for idx, pts, rows, bad in posed_candidates(
        penetration, scene, meshes, batch, c, origin, best.q, best.w, dtype, centerline, mesh_index
    ):
        r = scene.penetration_of(pts, rows, len(idx), penetration.distance)
        r.d_p[bad] = np.nan
        pen[idx], n_out[idx], n_past[idx] = r
    return Penetration(pen, n_out, n_past)
