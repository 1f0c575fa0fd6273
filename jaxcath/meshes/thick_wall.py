"""Thick-walled vessel models reduced to their lumen wall (step 9 of repair).

3-D printed phantoms (e.g. CathSim's ``low_tort.stl``) model the vessel with its wall: an
inner lumen surface and an outer surface joined by rims at the open ends. After capping, such a
model is a closed surface with a handle per extra end; :func:`lumen_of_wall` recognises it
(topology, then ray casting off each face) and picks out the faces of the lumen wall, which
:func:`jaxcath.meshes.repair.repair_mesh` keeps, reverses and caps again. Host-side numpy / scipy /
Open3D.
"""

from __future__ import annotations

import numpy as np

from .caps import boundary_loops, cap_records
from .geometry import face_geometry
from .scene import o3d_tensor
from .topology import edge_table, euler_characteristic

__all__ = ["lumen_of_wall"]

# Rays per face, and the share of the area that must look like a lumen wall.
_WALL_RAYS = 32
_WALL_SHARE = (0.2, 0.8)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _ray_scene(v: np.ndarray, f: np.ndarray):
    """Open3D ray-casting scene of a triangle surface."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d_tensor(np.ascontiguousarray(v, np.float32)), o3d_tensor(np.ascontiguousarray(f, np.uint32)))
    return scene


def _cast(scene, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(n,) hit distance (inf for a miss) of rays (n, 3) + (n, 3)."""
    rays = np.concatenate([origins, dirs], axis=-1).reshape(-1, 6).astype(np.float32)
    return scene.cast_rays(o3d_tensor(rays))["t_hit"].numpy().astype(np.float64)


def _escape_fraction(scene, centre: np.ndarray, nrm: np.ndarray, eps: float, n_rays: int = _WALL_RAYS) -> np.ndarray:
    """(F,) share of rays from each face that leave the model.

    Rays start just off the face, on its outward side, spread over the hemisphere around its
    normal. From the outer wall of a vessel most rays escape; from the lumen wall (whose
    outward side faces into the lumen) almost none do.
    """
    d = _fibonacci_sphere(n_rays)
    out = np.empty(len(centre))
    chunk = max(1, 400_000 // n_rays)
    for s in range(0, len(centre), chunk):
        nn = nrm[s : s + chunk]
        dirs = d[None] * np.sign(nn @ d.T)[:, :, None]  # mirror into the outward hemisphere
        o = np.broadcast_to((centre[s : s + chunk] + eps * nn)[:, None], dirs.shape)
        hit = _cast(scene, o, dirs).reshape(len(nn), n_rays)
        out[s : s + chunk] = np.isinf(hit).mean(axis=1)
    return out


def _nested_caps(v: np.ndarray, f: np.ndarray, caps) -> bool:
    """True if two caps lie in one plane, one inside the other: the inner and outer wall of a
    thick-walled model left open at the same end (like the inlet of CathSim's phantom)."""
    recs = cap_records(v, f, caps)
    for i, a in enumerate(recs):
        for b in recs[i + 1 :]:
            if abs(float(a.normal @ b.normal)) < 0.95:
                continue
            gap = b.centre - a.centre
            big = max(a.radius, b.radius)
            if abs(float(gap @ a.normal)) < 0.2 * big and np.linalg.norm(gap) < 0.5 * big:
                return True
    return False


def _split_by_score(g, score: np.ndarray, area: np.ndarray, threshold: float) -> np.ndarray:
    """(F,) bool lumen mask: faces scoring below ``threshold``, cleaned to one piece.

    The largest connected piece of the low-score faces is kept; every piece of the other
    label except its largest (the outer wall with its rims) is an island inside the lumen
    and joins it.
    """
    from scipy.sparse.csgraph import connected_components

    inner = score < threshold
    for label in (True, False):
        sel = np.flatnonzero(inner == label)
        if len(sel) == 0:
            continue
        _, lab = connected_components(g[sel][:, sel], directed=False)
        big = lab == np.argmax(np.bincount(lab, weights=area[sel]))
        inner[sel[~big]] = not label
    return inner


def _euler_capped(f: np.ndarray, n_vertices: int) -> int:
    """Euler characteristic of a surface (F, 3) once each boundary loop is capped."""
    return euler_characteristic(f, n_vertices) + len(boundary_loops(f, n_vertices))


def lumen_of_wall(v: np.ndarray, f: np.ndarray, n_faces: int, caps) -> np.ndarray | None:
    """Faces of the lumen wall if the closed surface is a thick-walled vessel model, else None.

    A lumen surface capped at its ends is a topological sphere (Euler characteristic 2). A
    vessel modelled with its wall (inner surface, outer surface, and rims joining them at each
    open end, as in 3-D printed phantoms) is a sphere with a handle per extra end, so its
    Euler characteristic is below 2; an end left open without a rim shows as two nested caps
    in one plane. Only then is the model examined further: rays cast off each face
    (:func:`_escape_fraction`) hardly ever escape from the lumen wall and mostly escape from
    the outer wall. It is taken for a wall model if 20-80 % of the area looks like lumen
    wall, and that wall is thin: along the inward normal the material is under 0.3 times as
    thick as the lumen is wide along the outward normal (a torus, say, has Euler
    characteristic 0 but is a solid lumen, not a wall). The split is made at an escape share
    of 0.6 (0.5 or 0.7 if that does not give a lumen that caps to a sphere), without
    smoothing the scores: averaging blurs the sharp rims and, at a self-intersecting branch
    junction, turned a crease into a long slit.

    Parameters
    ----------
    v : (V, 3) float64, mm
    f : (F, 3) int64
        Closed, outward surface; its first ``n_faces`` faces are the input's, the rest caps.
    n_faces : int
        Number of input (not cap) faces.
    caps : list
        The cap ranges of :func:`jaxcath.meshes.caps.cap_loops`.

    Returns
    -------
    mask : (n_faces,) bool or None
        True for the lumen-wall faces among the input's; None if the surface is not a
        thick-walled model.
    """
    if euler_characteristic(f, len(v)) >= 2 and not _nested_caps(v, f, caps):
        return None
    scene = _ray_scene(v, f)
    f_in = f[:n_faces]
    nrm, area, centre = face_geometry(v, f_in)
    t = v[f_in]
    eps = 1e-3 * float(np.linalg.norm(t[:, 1] - t[:, 0], axis=1).mean())  # rays start this far off
    score = _escape_fraction(scene, centre, nrm, eps)
    cand = score < 0.5
    share = area[cand].sum() / area.sum()
    if not _WALL_SHARE[0] <= share <= _WALL_SHARE[1]:
        return None
    across = _cast(scene, centre[cand] + eps * nrm[cand], nrm[cand])  # the lumen
    through = _cast(scene, centre[cand] - eps * nrm[cand], -nrm[cand])  # the wall
    across, through = across[np.isfinite(across)], through[np.isfinite(through)]
    if not len(across) or not len(through) or np.median(through) > 0.3 * np.median(across):
        return None
    g = edge_table(f_in, len(v)).face_graph(n_faces)
    first = None
    for threshold in (0.6, 0.5, 0.7):
        inner = _split_by_score(g, score, area, threshold)
        if _euler_capped(f_in[inner], len(v)) == 2:
            return inner
        first = inner if first is None else first
    return first
