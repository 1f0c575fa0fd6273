"""The anatomy container: a vessel lumen surface with its centre line (host-side numpy).

Coordinate convention of the built-in aorta (patient frame, mm): ``+z`` cranial (head), ``+x``
patient left, ``+y`` anterior. A patient mesh keeps its own frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    """

    vertices: np.ndarray
    faces: np.ndarray
    centerline: np.ndarray
    name: str
    radius: np.ndarray | None = None
    source: str = "builtin"
    notes: tuple[str, ...] = ()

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

    @property
    def centerline_length_mm(self) -> float:
        """Polyline length of ``centerline`` in mm (float)."""
        return float(np.linalg.norm(np.diff(self.centerline, axis=0), axis=1).sum())


# --------------------------------------------------------------------------- built-in
