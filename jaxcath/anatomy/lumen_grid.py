"""Voxelised vessel lumen: interior voxels, their wall distance, and the minimal-path graph.

Step 2 of :func:`jaxcath.anatomy.centerline.extract_centerline`: a regular grid (about 1 mm, coarser
if it would exceed ~4 M voxels) is classified inside/outside by ray casting (3-ray majority
vote, :meth:`jaxcath.study.penetration.AortaScene.outside`); each interior voxel gets its exact
distance to the wall (the inscribed-sphere radius), and the 26-connected interior voxels form
the graph the minimal path is found on. Host-side numpy / scipy / Open3D.
"""

from __future__ import annotations

import numpy as np

from ..meshes.scene import AortaScene, o3d_tensor

__all__ = ["LumenGrid", "voxel_size"]

_MAX_VOXELS = 4_000_000  # keeps occupancy + Dijkstra within a few seconds on 2 cores


class LumenGrid:
    """Voxelised lumen with exact wall distances, and the wall-distance query.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
    cap_faces : (k,) int
        Triangles that close the vessel ends: part of the inside test, not of the wall.
    h : float
        Voxel size, mm.

    Attributes
    ----------
    scene : AortaScene
        Inside/outside test of the whole closed surface.
    h : float, mm
        Voxel size.
    shape : tuple of 3 int
        Grid size, the bounding box plus one voxel all round.
    origin : (3,) float64, mm
        Centre of voxel (0, 0, 0).
    inside : bool array of ``shape``
        Voxel centres inside the surface.
    index : (N,) int64
        Linear voxel index of each interior voxel (graph node).
    centres : (N, 3) float64, mm
        Interior voxel centres.
    r : (N,) float64, mm
        Their distance to the wall (cap faces excluded).
    """

    def __init__(self, vertices, faces, cap_faces, h: float):
        import open3d as o3d

        self._o3d = o3d
        self.scene = AortaScene(vertices, faces)
        wall = np.ones(len(faces), bool)
        wall[cap_faces] = False
        if not wall.any():
            wall[:] = True
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d_tensor(np.asarray(vertices, np.float32))
        mesh.triangle.indices = o3d_tensor(np.asarray(faces, np.int32)[wall])
        self.wall = o3d.t.geometry.RaycastingScene()
        self.wall.add_triangles(mesh)

        self.h = h
        lo = np.min(vertices, axis=0) - h
        hi = np.max(vertices, axis=0) + h
        self.shape = tuple(int(k) for k in np.ceil((hi - lo) / h).astype(int))
        self.origin = lo + 0.5 * h  # centre of voxel (0, 0, 0)
        axes = [self.origin[k] + h * np.arange(self.shape[k]) for k in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.inside = ~self.scene.outside(grid).reshape(self.shape)
        self.index = np.flatnonzero(self.inside.ravel())  # node -> linear voxel index
        self.centres = grid[self.index]
        self.r = self.wall_distance(self.centres)

    def wall_distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) distance (mm) from points (n, 3) mm to the nearest wall triangle."""
        if len(points) == 0:
            return np.zeros(0)
        pts = o3d_tensor(np.ascontiguousarray(points, np.float32))
        return self.wall.compute_distance(pts).numpy().astype(np.float64)

    def graph(self, power: float = 2.0):
        """Sparse (N, N) 26-neighbour graph of interior voxels, cost = length / (r^p + eps)."""
        from scipy.sparse import coo_matrix

        node = np.full(self.inside.size, -1, np.int64)
        node[self.index] = np.arange(len(self.index))
        node = node.reshape(self.shape)
        rp = self.r**power
        eps = 1e-3 * self.h**power
        rows, cols, cost = [], [], []
        for off in _half_offsets():
            a = node[_slab(off, self.shape, 0)]
            b = node[_slab(off, self.shape, 1)]
            ok = (a >= 0) & (b >= 0)
            a, b = a[ok], b[ok]
            rows.append(a)
            cols.append(b)
            cost.append(self.h * np.linalg.norm(off) / (0.5 * (rp[a] + rp[b]) + eps))
        rows, cols, cost = map(np.concatenate, (rows, cols, cost))
        n = len(self.index)
        return coo_matrix((cost, (rows, cols)), shape=(n, n)).tocsr()

    def nearest_node(self, p: np.ndarray) -> tuple[int, float]:
        """Interior voxel nearest to point p (3,) mm, and its distance (mm)."""
        d = np.linalg.norm(self.centres - p, axis=1)
        i = int(np.argmin(d))
        return i, float(d[i])


def _half_offsets() -> list[np.ndarray]:
    """The 13 neighbour offsets of the 26-neighbourhood with the first nonzero entry > 0."""
    out = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                o = np.array([dx, dy, dz])
                nz = o[o != 0]
                if len(nz) and nz[0] > 0:
                    out.append(o)
    return out


def _slab(off, shape, which: int):
    """Slices selecting voxel a (which=0) or its neighbour a + off (which=1), over all a for
    which both lie in the grid."""
    sl = []
    for o, n in zip(off, shape):
        if o >= 0:
            sl.append(slice(0, n - o) if which == 0 else slice(o, n))
        else:
            sl.append(slice(-o, n) if which == 0 else slice(0, n + o))
    return tuple(sl)


def voxel_size(vertices, r_ref: float | None) -> float:
    """Voxel size for the lumen grid.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    r_ref : float or None, mm
        Radius of the narrower main vessel end, if known.

    Returns
    -------
    h : float, mm
        About 1 mm (a fifth of ``r_ref`` if that is smaller, at least 0.1 mm), coarsened so the
        bounding-box grid stays under ~4 M voxels.
    """
    h = 1.0 if r_ref is None else float(np.clip(0.2 * r_ref, 0.1, 1.0))
    ext = np.ptp(np.asarray(vertices), axis=0) + 2.0 * h
    return float(max(h, (np.prod(ext) / _MAX_VOXELS) ** (1.0 / 3.0)))
