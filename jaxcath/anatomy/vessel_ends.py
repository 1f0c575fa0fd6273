"""Flat vessel ends of a lumen surface: the candidate end points of its centre line.

A vessel end is either a cut face of the surface, found by :func:`find_vessel_ends` as a
planar, disc-shaped, sharp-rimmed patch of coplanar triangles, or a cap added by
:func:`jaxcath.meshes.repair.repair_mesh`, turned into a :class:`VesselEnd` by :func:`ends_from_caps`.
Its faces are left out of the *wall* when :mod:`jaxcath.anatomy.centerline` measures distances, so
the radius is the lumen radius right up to the ends. Host-side numpy / scipy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..meshes.geometry import face_geometry
from ..meshes.topology import edge_table

__all__ = ["VesselEnd", "find_vessel_ends", "ends_from_caps", "candidate_ends", "end_faces"]


@dataclass(frozen=True)
class VesselEnd:
    """A flat vessel end (a cut face of the lumen surface or a repair cap).

    Attributes
    ----------
    centre : (3,) float64, mm
        Area-weighted centroid of the end face.
    normal : (3,) float64
        Unit outward normal (pointing out of the lumen).
    radius : float, mm
        Equivalent radius ``sqrt(area / pi)``.
    area : float, mm^2
    face_ids : (k,) int64
        Indices of the triangles forming the end face (empty if unknown).
    lumen_radius : float, mm
        Lumen radius just inside the end (median inscribed radius 2-12 mm along the path in),
        filled in by :func:`jaxcath.anatomy.centerline.extract_centerline` without seeds (NaN otherwise, or when the end
        is not connected to the others). This is the width used to pick the main ends.
    """

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    area: float
    face_ids: np.ndarray = field(repr=False)
    lumen_radius: float = float("nan")


def find_vessel_ends(
    vertices, faces, *, angle_deg: float = 12.0, min_disc: float = 0.4, min_radius_mm: float = 0.5
) -> list[VesselEnd]:
    """Flat vessel ends of a closed lumen surface: planar disc-shaped patches with a sharp rim.

    Triangles sharing an edge are grouped when their normals agree within ``angle_deg`` (12 deg:
    a cap meshed in any pattern, a fan over a slightly uneven rim included, stays one group,
    while the rim between cap and wall is a crease of 45 deg or more). A group is a vessel end
    when it is planar (every vertex within 2% of its equivalent radius of
    the fitted plane), disc-like (area >= ``min_disc`` * pi * R_max^2, R_max the farthest rim
    vertex from the centroid: a circle gives 1, wall strips of a coarse tube give ~0), has at
    least 6 rim vertices, and meets the wall at a sharp rim all round (90% of the neighbouring
    wall faces at more than 45 deg to the end plane: an end cut up to 45 deg oblique), which
    rejects flat spots and facets of a coarse wall (there the surface continues in-plane on
    some side).

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Outward-oriented triangles.

    Returns
    -------
    list of VesselEnd, widest first.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n, area, cen = face_geometry(v, f)
    pairs = edge_table(f, len(v)).adjacent_faces()
    dots = np.einsum("ij,ij->i", n[pairs[:, 0]], n[pairs[:, 1]])
    flat = dots > np.cos(np.deg2rad(angle_deg))
    g = coo_matrix((np.ones(flat.sum()), (pairs[flat, 0], pairs[flat, 1])), shape=(len(f),) * 2)
    ncomp, label = connected_components(g, directed=False)
    counts = np.bincount(label, minlength=ncomp)
    patch_area = np.bincount(label, weights=area, minlength=ncomp)
    # most groups are the 1-2 triangles of a wall quad: drop the small ones before testing
    keep = (counts >= 4) & (patch_area >= np.pi * min_radius_mm**2)
    ends = []
    order = np.argsort(label, kind="stable")
    first = np.concatenate([[0], np.cumsum(counts)])
    # each patch's rim edges (face pairs across two patches), grouped by patch once: testing a
    # patch then costs its own size, not a pass over every edge of the mesh per patch
    lab = label[pairs]
    cross = np.flatnonzero(lab[:, 0] != lab[:, 1])
    side = np.concatenate([lab[cross, 0], lab[cross, 1]])
    by_patch = np.concatenate([cross, cross])[np.argsort(side, kind="stable")]
    rim_first = np.concatenate([[0], np.cumsum(np.bincount(side, minlength=ncomp))])
    for c in np.flatnonzero(keep):
        ids = order[first[c] : first[c + 1]]
        rim_pairs = pairs[by_patch[rim_first[c] : rim_first[c + 1]]]
        end = _patch_as_end(v, f, n, area, cen, rim_pairs, ids, min_disc, min_radius_mm)
        if end is not None:
            ends.append(end)
    return sorted(ends, key=lambda e: -e.radius)


def _patch_as_end(v, f, n, area, cen, pairs, ids, min_disc, min_radius_mm):
    """A :class:`VesselEnd` from the planar patch of faces ``ids`` if it passes the end tests,
    else None. ``pairs`` (k, 2) are the adjacent face pairs with one face in the patch (its rim
    edges; any superset of them works)."""
    a = area[ids]
    tot = float(a.sum())
    radius = np.sqrt(tot / np.pi)
    if radius < min_radius_mm:
        return None
    normal = (n[ids] * a[:, None]).sum(axis=0)
    if np.linalg.norm(normal) < 0.5 * tot:  # the normals mostly cancel: a curved or closed patch, not a flat face
        return None
    normal /= np.linalg.norm(normal)
    centre = (cen[ids] * a[:, None]).sum(axis=0) / tot
    pv = np.unique(f[ids])
    if np.abs((v[pv] - centre) @ normal).max() > 0.02 * radius:
        return None  # curved (a slowly turning wall region), not a flat cut
    # rim: edges of the patch with a face outside it on the other side
    inside = np.isin(pairs, ids)
    rim = inside[:, 0] ^ inside[:, 1]
    rim_pairs = pairs[rim]
    outer = np.where(inside[rim, 0], rim_pairs[:, 1], rim_pairs[:, 0])
    rim_verts = np.unique(f[np.where(inside[rim, 0], rim_pairs[:, 0], rim_pairs[:, 1])])
    rim_verts = np.intersect1d(rim_verts, np.unique(f[outer]))
    if len(rim_verts) < 6:
        return None
    r_max = np.linalg.norm(v[rim_verts] - centre, axis=1).max()
    if tot < min_disc * np.pi * r_max**2:
        return None
    if np.quantile(np.abs(n[outer] @ normal), 0.9) > np.cos(np.deg2rad(45.0)):
        # the surface continues past part of the rim: a flat spot or facet, not a cut end
        return None
    return VesselEnd(centre=centre, normal=normal, radius=float(radius), area=tot, face_ids=ids)


def ends_from_caps(v, f, caps) -> list[VesselEnd]:
    """:class:`VesselEnd` objects for caps given as objects with ``.centre`` and ``.radius``
    (``.normal``, ``.n_boundary`` and ``.face_ids`` used when present).

    The cap's triangles are left out of the wall, so they must be known: from ``.face_ids``;
    else from the face order of :func:`jaxcath.meshes.repair.repair_mesh` (input faces first, then
    the caps loop after loop, each a fan of ``n_boundary`` triangles or an ear clipping of
    ``n_boundary - 2``), accepted only if each group is a disc bounded by ``n_boundary``
    edges; else as the near-coplanar triangles near the centre (exact for planar caps).

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        Closed, outward surface the caps belong to.
    caps : sequence of objects with ``.centre`` (3,) mm and ``.radius`` mm
        E.g. the :class:`jaxcath.meshes.caps.Cap` records of a repair report.

    Returns
    -------
    list of VesselEnd, widest first (``face_ids`` the cap's triangles; the normal made to
    point outward).
    """
    n, area, cen = face_geometry(v, f)
    groups = _cap_groups_from_order(v, f, caps)
    out = []
    for k, cap in enumerate(caps):
        c = np.asarray(cap.centre, np.float64).reshape(3)
        r = float(cap.radius)
        nrm = getattr(cap, "normal", None)
        if getattr(cap, "face_ids", None) is not None:
            ids = np.asarray(cap.face_ids, np.int64)
        elif groups is not None:
            ids = groups[k]
        else:
            near = np.linalg.norm(cen - c, axis=1) < 1.2 * r
            if nrm is None and near.any():
                nrm = (n[near] * area[near, None]).sum(axis=0)
            nrm = _unit(nrm)
            # loose tolerances: a cap fitted to a slightly non-planar rim is only nearly flat
            ids = np.flatnonzero(near & (np.abs((cen - c) @ nrm) < 0.1 * r) & (np.abs(n @ nrm) > np.cos(0.17)))
        if nrm is None:
            nrm = (n[ids] * area[ids, None]).sum(axis=0) if len(ids) else None
        nrm = _unit(nrm)
        if len(ids) and (n[ids] @ nrm) @ area[ids] < 0:  # make the normal point outward
            nrm = -nrm
        out.append(VesselEnd(centre=c, normal=nrm, radius=r, area=float(area[ids].sum()), face_ids=ids))
    return sorted(out, key=lambda e: -e.radius)


def candidate_ends(v, f, caps=None) -> list[VesselEnd]:
    """Every vessel end of a closed lumen surface: the caps a repair added, and the flat cut
    faces of the rest of the surface.

    A surface that arrives closed (a segmentation tool's watertight lumen, a run folder's own
    ``aorta.ply``) gets no caps from repair: its vessel ends are its planar cut faces, of any
    tessellation, found by :func:`find_vessel_ends`. A surface that arrived open at some ends
    and cut flat at others has both kinds, so both are always looked for; a flat face that is
    (or overlaps) a cap is counted once, as the cap.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        Closed, outward surface.
    caps : sequence of objects with ``.centre`` and ``.radius``, optional
        The repair's caps (:func:`ends_from_caps`).

    Returns
    -------
    list of VesselEnd, widest first.
    """
    capped = ends_from_caps(v, f, caps) if caps else []
    taken = np.zeros(len(f), bool)
    for e in capped:
        taken[e.face_ids] = True
    flat = [
        e
        for e in find_vessel_ends(v, f)
        if not taken[e.face_ids].any()
        and all(np.linalg.norm(e.centre - c.centre) > 0.5 * max(e.radius, c.radius) for c in capped)
    ]
    return sorted(capped + flat, key=lambda e: -e.radius)


def end_faces(v, f, caps=None, ends=None) -> np.ndarray:
    """(k,) int64, sorted: the triangles of every vessel end of a closed lumen surface
    (:func:`candidate_ends`, unless ``ends`` gives them): the faces that close the vessel, not
    its wall."""
    ends = candidate_ends(v, f, caps) if ends is None else ends
    ids = [np.asarray(e.face_ids, np.int64) for e in ends]
    return np.unique(np.concatenate(ids)) if ids else np.zeros(0, np.int64)


def _unit(x) -> np.ndarray:
    """Unit 3-vector (``+z`` for None or zero)."""
    x = np.asarray(x if x is not None else [0.0, 0.0, 1.0], np.float64).reshape(3)
    nx = np.linalg.norm(x)
    return x / nx if nx > 0 else np.array([0.0, 0.0, 1.0])


def _cap_groups_from_order(v, f, caps) -> list[np.ndarray] | None:
    """Face indices of each cap, read from the tail of the face list (repair's order), or None
    if the caps lack ``n_boundary`` or any group fails the disc check."""
    nb = [int(b) for c in caps if (b := getattr(c, "n_boundary", None)) is not None]
    if not caps or len(nb) != len(caps):
        return None
    groups: list[np.ndarray] = []  # last cap first
    stop = len(f)
    for k in range(len(caps) - 1, -1, -1):  # walk back from the last cap
        b = nb[k]
        fan_ok = False
        if stop - b >= 0 and b >= 3:  # a fan: b triangles sharing the centre vertex
            t = f[stop - b : stop]
            shared = set(t[0].tolist()).intersection(*(set(row.tolist()) for row in t[1:]))
            centre = np.asarray(caps[k].centre, np.float64)
            fan_ok = any(np.allclose(v[i], centre, atol=1e-9) for i in shared)
        size = b if fan_ok else max(1, b - 2)
        ids = np.arange(stop - size, stop)
        if stop - size < 0 or _boundary_edge_count(f[ids], len(v)) != b:
            return None
        groups.append(ids)
        stop -= size
    return groups[::-1]


def _boundary_edge_count(t: np.ndarray, n_vertices: int) -> int:
    """Number of edges used by exactly one of the triangles t (k, 3) int64."""
    return int((edge_table(t, n_vertices).count == 1).sum())
