"""Catheter surface meshes: a static template per configuration, posed by the kinematics.

Each component is its own closed, outward-wound triangulated surface: a cylinder (rigid parts)
or a torus section following the arc (actuators), closed with a disk at each end. A template
vertex is described by its part, its arc length within the part and its offset in the
cross-section, so the same :func:`~jaxcath.catheter.kinematics.chain_points` that gives the centre line
gives the mesh at any pose (and is differentiable). Templates are padded to a common vertex
count; padding vertices repeat vertex 0 and are masked.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import jax
import numpy as np

from .design import Configuration
from .kinematics import chain_points, chain_poses


@dataclass(frozen=True)
class MeshTemplate:
    """Template of one configuration's mesh.

    Attributes
    ----------
    part : (V,) int
    s : (V,) float, mm
        Arc length within the part.
    radial : (V, 2) float, mm
        Offset along the part frame's (v, n) axes.
    faces : (F, 3) int
        Outward-wound triangles.
    ring : (V,) int
        Ring of each vertex: vertices sharing a part and an arc length share a frame.
    ring_part, ring_s, ring_radius : (R,) int, float mm, float mm
        Part, arc length and radius of each ring (a cap centre is a ring of radius 0).
    """

    part: np.ndarray
    s: np.ndarray
    radial: np.ndarray
    faces: np.ndarray
    ring: np.ndarray
    ring_part: np.ndarray
    ring_s: np.ndarray
    ring_radius: np.ndarray


@functools.lru_cache(maxsize=256)
def _tube(length: float, radius: float, res: float):
    """One closed cylinder/torus-section surface, its vertices numbered from 0: (s, radial,
    faces, ring, ring_s, ring_radius), ``ring`` indexing its distinct (arc length, radius)
    pairs in sorted order. Cached, read-only: a sweep's thousands of configurations are
    made of a few dozen distinct parts."""
    n_around = max(8, int(math.ceil(2 * math.pi * radius / res)))
    n_rings = max(2, int(math.ceil(length / res)) + 1)
    n_cap = max(1, int(math.ceil(radius / res)))
    phi = 2 * math.pi * np.arange(n_around) / n_around
    ring = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    s_side = np.linspace(0.0, length, n_rings)
    # vertices: side rings, then for each cap its inner rings (outer to inner) and a centre
    s_list, r_list = [np.repeat(s_side, n_around)], [np.tile(radius * ring, (n_rings, 1))]
    cap_radii = radius * (1 - np.arange(1, n_cap) / n_cap)
    for s_cap in (0.0, length):
        s_list.append(np.full(len(cap_radii) * n_around + 1, s_cap))
        r_list.append(np.concatenate([(r * ring) for r in cap_radii] + [np.zeros((1, 2))]))
    s = np.concatenate(s_list)
    radial = np.concatenate(r_list)

    faces = []
    a = np.arange(n_around)
    b = (a + 1) % n_around

    def strip(r0, r1):
        # ring r0 -> ring r1 (both n_around long); orientation fixed by the callers' order
        return np.concatenate([np.stack([r0[a], r0[b], r1[b]], 1), np.stack([r0[a], r1[b], r1[a]], 1)])

    def fan(r0, centre):
        return np.stack([r0[a], r0[b], np.full(n_around, centre)], 1)

    side = [np.arange(k * n_around, (k + 1) * n_around) for k in range(n_rings)]
    for k in range(n_rings - 1):
        faces.append(strip(side[k], side[k + 1]))
    base = n_rings * n_around
    per_cap = len(cap_radii) * n_around + 1
    for ci, (edge, flip) in enumerate(((side[0], True), (side[-1], False))):
        start = base + ci * per_cap
        rings = [edge] + [start + m * n_around + np.arange(n_around) for m in range(len(cap_radii))]
        centre = start + per_cap - 1
        cap = [strip(rings[m], rings[m + 1]) for m in range(len(rings) - 1)] + [fan(rings[-1], centre)]
        cap = np.concatenate(cap)
        faces.append(cap[:, ::-1] if flip else cap)
    f = np.concatenate(faces)  # side strips wind outward in a right-handed (u, v, n) frame
    # rings: vertices sharing an arc length and a radius share a frame (rounded, so that the
    # cap's outer ring is the side's end ring)
    rr = np.round(np.hypot(radial[:, 0], radial[:, 1]), 9)
    keys, inv = np.unique(np.stack([np.round(s, 9), rr], axis=1), axis=0, return_inverse=True)
    out = (s, radial, f.astype(np.int64), inv.reshape(-1).astype(np.int32), keys[:, 0], keys[:, 1])
    for x in out:
        x.setflags(write=False)
    return out


def mesh_template(config: Configuration, resolution_mm: float) -> MeshTemplate:
    """Template mesh of a configuration at about ``resolution_mm`` vertex spacing.

    The parts' surfaces follow one another (vertices, then rings, numbered part by part), so
    the rings come sorted by (part, arc length, radius)."""
    tubes = [_tube(float(p.length_mm), p.diameter_mm / 2, float(resolution_mm)) for p in config.parts]
    nv = np.cumsum([0] + [len(t[0]) for t in tubes])
    nr = np.cumsum([0] + [len(t[4]) for t in tubes])
    cat = lambda k, off=None: np.concatenate([t[k] + (off[i] if off is not None else 0) for i, t in enumerate(tubes)])
    part = np.repeat(np.arange(len(tubes), dtype=np.int32), np.diff(nv))
    return MeshTemplate(
        part,
        cat(0),
        cat(1),
        cat(2, nv),
        cat(3, nr.astype(np.int32)),
        np.repeat(np.arange(len(tubes), dtype=np.int32), np.diff(nr)),
        cat(4),
        cat(5),
    )


@dataclass(frozen=True)
class MeshBatch:
    """Padded templates of C configurations: part (C, V) int, s (C, V) mm, radial (C, V, 2) mm,
    mask (C, V) bool, ring (C, V) int, ring_part (C, R) int, ring_s (C, R) mm, ring_radius
    (C, R) mm, and the per-configuration faces (list of (F_c, 3) int)."""

    part: np.ndarray
    s: np.ndarray
    radial: np.ndarray
    mask: np.ndarray
    faces: list
    ring: np.ndarray
    ring_part: np.ndarray
    ring_s: np.ndarray
    ring_radius: np.ndarray

    @property
    def n_vertices(self) -> np.ndarray:
        return self.mask.sum(axis=1)


def pack_meshes(
    configs: list[Configuration], resolution_mm: float, n_vertices: int | None = None, n_rings: int | None = None
) -> MeshBatch:
    """Templates of every configuration, padded to the largest vertex and ring counts (or to
    ``n_vertices`` and ``n_rings`` where they are larger: fixed shapes for changing designs)."""
    temps = [mesh_template(c, resolution_mm) for c in configs]
    V = max(max(len(t.s) for t in temps), n_vertices or 0)
    C = len(temps)
    part = np.zeros((C, V), np.int32)
    s = np.zeros((C, V))
    radial = np.zeros((C, V, 2))
    mask = np.zeros((C, V), bool)
    R = max(max(len(t.ring_s) for t in temps), n_rings or 0)
    ring = np.zeros((C, V), np.int32)
    ring_part = np.zeros((C, R), np.int32)
    ring_s = np.zeros((C, R))
    ring_radius = np.zeros((C, R))
    for i, t in enumerate(temps):
        n = len(t.s)
        part[i, :n], s[i, :n], radial[i, :n], mask[i, :n] = t.part, t.s, t.radial, True
        part[i, n:], s[i, n:], radial[i, n:] = t.part[0], t.s[0], t.radial[0]
        ring[i, :n], ring[i, n:] = t.ring, t.ring[0]
        m = len(t.ring_s)
        ring_part[i, :m], ring_s[i, :m], ring_radius[i, :m] = t.ring_part, t.ring_s, t.ring_radius
        ring_part[i, m:], ring_s[i, m:], ring_radius[i, m:] = t.ring_part[0], t.ring_s[0], t.ring_radius[0]
    return MeshBatch(part, s, radial, mask, [t.faces for t in temps], ring, ring_part, ring_s, ring_radius)


@jax.jit
def pose_vertices(q, origin, w, part_length, part_actuator, part, s, radial):
    """World vertices (B, V, 3) of B posed meshes (all arguments batched on axis 0)."""
    return jax.vmap(chain_points)(q, origin, w, part_length, part_actuator, part, s, radial)


def pose_mesh(q, origin, w, part_length, part_actuator, ring_part, ring_s, ring, radial):
    """One posed mesh, one frame per ring (cheaper than :func:`chain_points` per vertex).

    Returns vertices (V, 3) mm and ring centres (R, 3) mm.
    """
    centres, frames = chain_poses(q, origin, w, part_length, part_actuator, ring_part, ring_s)
    f = frames[ring]
    return centres[ring] + f[:, :, 1] * radial[:, :1] + f[:, :, 2] * radial[:, 1:], centres
