"""The Open3D ray-casting scene of a watertight aorta surface (host side).

One :class:`AortaScene` answers the geometric questions every stage asks of the wall: inside
or outside (ray casting, a majority vote over 3 rays), the distance to the nearest triangle,
the largest inscribed radius around centre-line points, and eq. (10)'s per-vertex penetration.

The surface is closed, but not all of it is wall: the faces that close the vessel's ends (the
repair's caps, the cut faces of a closed segmentation) only bound the modelled piece of the
vessel. An outside point whose nearest triangle is such an end face has left through an end:
it is counted as *past an end*, never as penetration.
Repair, centre-line extraction, SynthAorta, anatomy loading and the penetration stage use it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import JaxcathError

__all__ = ["AortaScene", "Penetration", "check_watertight", "o3d_tensor"]


def o3d_tensor(array: np.ndarray):
    """An ``open3d.core.Tensor`` copy of ``array`` (its dtype and shape).

    Why a function: Open3D's stub declares ``Tensor(np_array, dtype, device)`` with no defaults,
    while the binding has them (the array's dtype, the CPU); the one type-checker exception for
    that stub lives here instead of at every call.
    """
    import open3d as o3d

    return o3d.core.Tensor(array)  # pyright: ignore[reportCallIssue]  (the stub lacks the defaults)


class Penetration(NamedTuple):
    """Eq. (10) per posed mesh: ``d_p`` (B,) mm^2 (NaN for a mesh with a non-finite vertex),
    ``n_out`` (B,) vertices outside the wall, ``n_past`` (B,) vertices past a vessel end
    (outside the surface, nearest an end face: not penetration, not in ``d_p``)."""

    d_p: np.ndarray
    n_out: np.ndarray
    n_past: np.ndarray


class AortaScene:
    """Ray-casting scene and vertex k-d tree of an aorta mesh.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        A closed (watertight) surface: inside/outside is undefined otherwise.
    end_faces : (k,) int, optional
        The faces that close the vessel's ends (not wall); none by default.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, end_faces: np.ndarray | None = None):
        import open3d as o3d
        from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled, no stub)

        self.vertices = np.asarray(vertices, np.float64)
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d_tensor(self.vertices.astype(np.float32))
        mesh.triangle.indices = o3d_tensor(np.asarray(faces, np.int32))
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(mesh)
        self.tree = cKDTree(self.vertices)
        self.is_end = np.zeros(len(faces), bool)
        self._end_centre, self._end_radius = np.zeros((0, 3)), np.zeros(0)
        if end_faces is not None and len(end_faces):
            self.is_end[np.asarray(end_faces, np.int64)] = True
            self._end_centre, self._end_radius = _bounding_spheres(self.vertices, np.asarray(faces)[self.is_end])

    def past_end(self, points: np.ndarray, to_vertex: np.ndarray | None = None) -> np.ndarray:
        """(n,) bool: of points (n, 3) mm known to be outside, those whose nearest triangle is
        an end face (they left the vessel through an end, not through its wall).
        ``to_vertex`` (n,) mm: each point's distance to its nearest mesh vertex, if known."""
        past = np.zeros(len(points), bool)
        if len(points) == 0 or not len(self._end_radius):
            return past
        points = np.asarray(points, np.float64)
        # only points that may be nearer an end face than anything else need the closest-
        # triangle query: an end is at least (distance to its bounding sphere) away, and the
        # surface at most as far as the nearest mesh vertex
        if to_vertex is None:
            to_vertex = np.asarray(self.tree.query(points, workers=-1)[0])
        to_end = np.full(len(points), np.inf)
        for c, r in zip(self._end_centre, self._end_radius):  # a few vessel ends
            to_end = np.minimum(to_end, np.linalg.norm(points - c, axis=1) - r)
        near = np.flatnonzero(to_end <= to_vertex + 1e-6)
        if len(near):
            pts = o3d_tensor(np.ascontiguousarray(points[near], np.float32))
            past[near] = self.is_end[self.scene.compute_closest_points(pts)["primitive_ids"].numpy().astype(np.int64)]
        return past

    def outside_wall(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: points (n, 3) mm outside the surface through its wall (:meth:`outside`,
        less those :meth:`past_end`)."""
        out = self.outside(points) if len(points) else np.zeros(0, bool)
        i = np.flatnonzero(out)
        out[i[self.past_end(points[i])]] = False
        return out

    def outside(self, points: np.ndarray, nsamples: int = 3) -> np.ndarray:
        """(n,) bool: points (n, 3) mm outside the surface (ray-casting parity).

        A majority vote over ``nsamples`` rays: with a single ray, a ray grazing an edge or a
        vertex of the surface gets the parity wrong now and then (seen on the built-in aorta:
        catheter vertices 7-8 mm inside the lumen reported outside, each adding ~60 mm^2).
        """
        pts = o3d_tensor(np.ascontiguousarray(points, np.float32))
        return self.scene.compute_occupancy(pts, nsamples=nsamples).numpy() == 0

    def nearest_sq(self, points: np.ndarray) -> np.ndarray:
        """(n,) squared distance (mm^2) from points (n, 3) to the nearest mesh vertex."""
        if len(points) == 0:
            return np.zeros(0)
        d, _ = self.tree.query(points, workers=-1)
        return d * d

    def inscribed_radius(self, points: np.ndarray) -> np.ndarray:
        """(n,) radius of the largest ball around each point that lies inside the surface, mm
        (0 for points outside): the distance to the nearest point of any triangle."""
        pts = o3d_tensor(np.ascontiguousarray(points, np.float32))
        d = self.scene.compute_distance(pts).numpy().astype(np.float64)
        return np.where(self.outside(points), 0.0, d)

    def nearest_wall_point(self, points: np.ndarray, distance: str = "vertex") -> np.ndarray:
        """(n, 3) mm: each point's nearest aorta-mesh vertex (``distance="vertex"``, eq. 10 as
        written) or nearest point of the triangles (``"surface"``)."""
        if len(points) == 0:
            return np.zeros((0, 3))
        if distance == "surface":
            pts = o3d_tensor(np.ascontiguousarray(points, np.float32))
            return self.scene.compute_closest_points(pts)["points"].numpy().astype(np.float64)
        _, i = self.tree.query(points, workers=-1)
        return self.vertices[i]

    def contacts(
        self, vertices: np.ndarray, mask: np.ndarray, inside: np.ndarray | None = None, distance: str = "vertex"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Which vertices of a batch of posed meshes are outside the wall, and the wall point
        each is measured to (vertices past an end are not outside the wall).

        Parameters
        ----------
        vertices : (B, V, 3) float, mm
        mask : (B, V) bool
            Real (unpadded) vertices.
        inside : (B, V) bool, optional
            Vertices already known to be inside (a conservative screen); not ray-cast.
        distance : {"vertex", "surface"}
            See :meth:`nearest_wall_point`.

        Returns
        -------
        out : (B, V) bool
        wall : (B, V, 3) float, mm
            The nearest wall point of each outside vertex (the vertex itself elsewhere).
        """
        B, V, _ = vertices.shape
        flat = vertices.reshape(-1, 3)
        finite = np.all(np.isfinite(flat), axis=1)
        sel = mask.reshape(-1) & finite
        if inside is not None:
            sel &= ~inside.reshape(-1)
        out = np.zeros(len(flat), bool)
        out[sel] = self.outside_wall(flat[sel])
        wall = np.where(finite[:, None], flat, 0.0)
        wall[out] = self.nearest_wall_point(flat[out], distance)
        return out.reshape(B, V), wall.reshape(B, V, 3)

    def penetration(
        self, vertices: np.ndarray, mask: np.ndarray, inside: np.ndarray | None = None, distance: str = "vertex"
    ) -> Penetration:
        """Eq. (10) for a batch of posed meshes (arguments as :meth:`contacts`).

        Returns
        -------
        Penetration
            ``d_p`` (B,) mm^2 (NaN for a mesh with a non-finite vertex), ``n_out`` (B,) the
            vertices outside the wall, ``n_past`` (B,) those past an end (not in ``d_p``).
        """
        # only the candidates and the outside vertices are touched: a batch holds millions of
        # vertices, and full-size temporaries cost more than the ray casting itself
        B, V, _ = vertices.shape
        flat = vertices.reshape(-1, 3)
        real = mask.reshape(-1)
        finite = np.isfinite(flat).all(axis=1)
        sel = real & finite
        if inside is not None:
            sel &= ~inside.reshape(-1)
        cand = np.flatnonzero(sel)
        res = self.penetration_of(flat[cand], cand // V, B, distance)
        res.d_p[~(finite | ~real).reshape(B, V).all(axis=1)] = np.nan
        return res

    def penetration_of(self, points: np.ndarray, rows: np.ndarray, B: int, distance: str = "vertex") -> Penetration:
        """Eq. (10) from candidate vertices alone: points (n, 3) mm, each of mesh ``rows`` (n,)
        of B; every other vertex is known to be inside. Returns d_p (B,) mm^2, n_out (B,) the
        vertices outside the wall and n_past (B,) those past an end (left out of d_p)."""
        out = self.outside(points) if len(points) else np.zeros(0, bool)
        pts = np.asarray(points[out], np.float64)
        row = np.asarray(rows)[out]
        to_vertex, near = self.tree.query(pts, workers=-1) if len(pts) else (np.zeros(0), np.zeros(0, np.int64))
        past = self.past_end(pts, to_vertex)
        pts, row_wall = pts[~past], row[~past]
        wall = self.vertices[near[~past]] if distance == "vertex" else self.nearest_wall_point(pts, distance)
        d2 = np.sum((pts - wall) ** 2, axis=1)
        return Penetration(
            np.bincount(row_wall, weights=d2, minlength=B).astype(np.float64),
            np.bincount(row_wall, minlength=B),
            np.bincount(row[past], minlength=B),
        )


def _bounding_spheres(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (g, 3) mm and radius (g,) mm of a ball around each connected group of faces
    (k, 3) (faces sharing a vertex): one per vessel end."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ids, inverse = np.unique(faces.ravel(), return_inverse=True)
    k = len(faces)
    inc = coo_matrix((np.ones(3 * k), (np.repeat(np.arange(k), 3), inverse)), shape=(k, len(ids))).tocsr()
    n, label = connected_components(inc @ inc.T, directed=False)
    centre, radius = np.zeros((n, 3)), np.zeros(n)
    for g in range(n):
        v = vertices[np.unique(faces[label == g])]
        centre[g] = v.mean(axis=0)
        radius[g] = np.linalg.norm(v - centre[g], axis=1).max()
    return centre, radius


def check_watertight(vertices: np.ndarray, faces: np.ndarray, name: str) -> None:
    """Raise a :class:`JaxcathError` if the aorta surface is not closed."""
    import trimesh

    m = trimesh.Trimesh(vertices, faces, process=False)
    if not m.is_watertight:
        raise JaxcathError(
            f"{name}: the aorta surface is not closed (watertight), so inside/outside is undefined; cap its open ends"
        )
