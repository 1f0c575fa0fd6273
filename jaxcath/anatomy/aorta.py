"""The anatomy container: a vessel lumen surface with its centre line (host-side numpy).

Coordinate convention of the built-in aorta (patient frame, mm): ``+z`` cranial (head), ``+x``
patient left, ``+y`` anterior. A patient mesh keeps its own frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..meshes.geometry import point_triangle_distance
from ..meshes.scene import AortaScene

__all__ = ["Aorta"]


@dataclass(frozen=True)
class Aorta:
    """A vessel lumen surface with its centre line.

    Attributes
    ----------
    vertices : (V, 3) float64, mm
        Surface mesh vertices.
    faces : (F, 3) int64
        Triangles (indices into ``vertices``), consistently wound with outward normals.
    centerline : (M, 3) float64, mm
        Centre line ordered from the access side (abdominal aorta) to the aortic valve.
    name : str
        Human-readable identifier.
    radius : (M,) float64, mm, or None
        Lumen radius at each centre-line point when known.
    source : str
        Where it came from (``"builtin"``, a mesh file, ``"synthaorta:PATH#N"``).
    notes : tuple of str
        What loading did, one line each (units taken, repairs, how the centre line was found).
    end_faces : (k,) int64, or None
        The triangles that close the vessel's ends (caps the repair added, the flat cut faces
        of a surface that arrived closed, the built-in tube's end disks). They are not wall: a
        catheter vertex past one of them has left the modelled vessel and is counted as past
        an end, never as penetration (eq. 10). None: unknown (every face is wall).
    """

    vertices: np.ndarray
    faces: np.ndarray
    centerline: np.ndarray
    name: str
    radius: np.ndarray | None = None
    source: str = "builtin"
    notes: tuple[str, ...] = ()
    end_faces: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        c = np.asarray(self.centerline, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must be (F, 3), got {f.shape}")
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 2:
            raise ValueError(f"centerline must be (M, 3) with M >= 2, got {c.shape}")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "centerline", c)
        if self.radius is not None:
            r = np.asarray(self.radius, dtype=np.float64)
            if r.shape != (c.shape[0],):
                raise ValueError(f"radius must be ({c.shape[0]},), got {r.shape}")
            object.__setattr__(self, "radius", r)
        if self.end_faces is not None:
            e = np.unique(np.asarray(self.end_faces, dtype=np.int64).reshape(-1))
            if len(e) and (e[0] < 0 or e[-1] >= f.shape[0]):
                raise ValueError(f"end_faces must index faces (0..{f.shape[0] - 1})")
            object.__setattr__(self, "end_faces", e)

    def scene(self):
        """The ray-casting :class:`~jaxcath.meshes.scene.AortaScene` of this surface, with its
        end faces marked (so eq. 10 and the contact map count only the wall)."""
        return AortaScene(self.vertices, self.faces, self.end_faces)

    def end_clearance(self, points: np.ndarray | None = None) -> np.ndarray:
        """(n,) mm: distance from each point (default: the centre line's) to the nearest end
        face; inf where the ends are unknown or there are none."""
        pts = self.centerline if points is None else np.asarray(points, np.float64)
        if self.end_faces is None or len(self.end_faces) == 0:
            return np.full(len(pts), np.inf)

        return point_triangle_distance(pts, self.vertices[self.faces[self.end_faces]])

    @property
    def centerline_length_mm(self) -> float:
        """Polyline length of ``centerline`` in mm (float)."""
        return float(np.linalg.norm(np.diff(self.centerline, axis=0), axis=1).sum())


# --------------------------------------------------------------------------- built-in
