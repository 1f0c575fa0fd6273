"""Repair and validation of an aorta lumen surface, so that inside/outside is defined.

A segmented aorta (CT -> marching cubes -> STL) usually arrives as an unmerged triangle soup,
open at every vessel end (descending/abdominal end, root, supra-aortic branches), sometimes with
flipped or duplicated triangles, floating specks, and the whole surface inside out.
:func:`repair_mesh` turns it into a closed, consistently wound surface with outward normals, in
these steps:

1. merge duplicate vertices (tolerance 1e-6 x the bounding-box diagonal);
2. drop degenerate faces (a repeated corner, or zero area) and duplicate faces (same corners);
3. drop unreferenced vertices;
4. resolve non-manifold edges (three or more faces on one edge): where the faces around an
   edge alternate in orientation (a wall welded to another, a stub or fin on a consistently
   wound model) each face is paired with the one across the solid behind it and every pair gets
   its own copy of the edge (:func:`jaxcath.meshes.nonmanifold.split_nonmanifold`); what is left
   is split into manifold sheets, kept largest first while no edge gets a third face;
5. keep the largest connected piece;
6. make the winding consistent (a breadth-first walk over the faces, flipping neighbours whose
   shared edge runs the same way);
7. cap every open boundary loop with a planar cap (a fan from the loop centre when the loop is
   star-shaped around it, else ear clipping), recording a :class:`Cap` per loop;
8. turn the normals outward (positive enclosed volume);
9. if the closed surface is a thick-walled vessel model (an inner lumen wall and an outer wall
   joined by rims at the open ends, as 3-D printed phantoms are, e.g. CathSim's
   ``low_tort.stl``), keep only the lumen wall and cap it again (see
   :func:`jaxcath.meshes.thick_wall.lumen_of_wall`);
10. check that every edge is shared by exactly two consistently wound faces.

:func:`load_mesh` is the whole chain used for ``aorta.mesh=FILE``: read, validate, detect the
units, repair.

The steps live in :mod:`jaxcath.meshes.topology` (1-6 and 10), :mod:`jaxcath.meshes.caps` (7-8, and the
:class:`Cap` records) and :mod:`jaxcath.meshes.thick_wall` (9); this module chains them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import JaxcathError
from .caps import Cap, cap_records, close_surface
from .geometry import bbox_diagonal
from .intersect import self_intersections
from .io import detect_units, read_mesh
from .nonmanifold import split_nonmanifold
from .thick_wall import lumen_of_wall
from .topology import (
    check_closed,
    drop_degenerate,
    drop_duplicates,
    drop_unreferenced,
    keep_largest,
    large_pieces,
    merge_vertices,
    orient,
    resolve_nonmanifold,
)

__all__ = ["Cap", "RepairReport", "MIN_FACES", "validate_mesh", "repair_mesh", "load_mesh", "load_mesh_scaled"]

MIN_FACES = 100  # fewer faces cannot describe an aorta with its branches

# Merge tolerance, relative to the bounding-box diagonal: far below any real edge (a 200 mm
# aorta at 1e-6 is 0.2 um) but above float32 round-off of STL coordinates.
_MERGE_REL = 1e-6
# A face whose area is below (this x diagonal)^2 has no geometric meaning (numerical zero).
_AREA_REL = 1e-9


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_mesh` changed (all counts are of the input after vertex merging).

    Attributes
    ----------
    merged_vertices : int
        Vertices merged into a coincident one.
    degenerate_faces, duplicate_faces : int
        Faces dropped (repeated corner or zero area; same corner set as an earlier face).
    flipped_faces : int
        Faces whose winding disagreed with the rest of the surface and was reversed.
    inverted : bool
        The surface as a whole faced inward and was turned inside out.
    unreferenced_vertices : int
        Vertices used by no face, dropped.
    small_components_removed : int
        Disconnected pieces dropped (all but the largest).
    caps : tuple of Cap
        One per capped boundary loop.
    nonmanifold_faces_removed : int
        Faces dropped to leave at most two faces on every edge.
    nonmanifold_edges_split : int
        Non-manifold edges split into manifold ones (their faces paired across the solid).
    wall_faces_removed : int
        Outer-wall and rim faces dropped when a thick-walled vessel model was reduced to its
        lumen (0 if the input was already a lumen surface).
    kept_piece, large_pieces_removed : tuple
        When a dropped piece had at least half the faces of the one kept: (faces, centre (3,)
        mm) of the kept piece, and one such pair per large dropped piece (else () and ()).
    crossing_edges, edges_tested : int
        Edges of the repaired surface (caps left out) found passing through another of its
        faces (:func:`jaxcath.meshes.intersect.self_intersections`), and how many were tested.
    """

    merged_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    flipped_faces: int = 0
    inverted: bool = False
    unreferenced_vertices: int = 0
    small_components_removed: int = 0
    caps: tuple = field(default_factory=tuple)
    nonmanifold_faces_removed: int = 0
    wall_faces_removed: int = 0
    nonmanifold_edges_split: int = 0
    kept_piece: tuple = ()
    large_pieces_removed: tuple = ()
    crossing_edges: int = 0
    edges_tested: int = 0
    edges_total: int = 0
    crossing_at: tuple = ()

    def warnings(self, name: str = "mesh") -> tuple[str, ...]:
        """One line per thing the repair accepted but a user should check: a self-intersecting
        surface, a dropped piece about as large as the one kept (named)."""
        out = []
        at = lambda c: ", ".join(f"{x:.1f}" for x in c)  # noqa: E731
        if self.large_pieces_removed:
            n0, c0 = self.kept_piece
            sizes = [n for n, _ in self.large_pieces_removed]
            if all(n == n0 for n in sizes):
                what = (
                    f"{len(sizes) + 1} disconnected pieces of equal size ({n0:,} faces each): kept the first "
                    f"in the file, around ({at(c0)}) mm, dropped the other{'s' if len(sizes) > 1 else ''}"
                )
            else:
                what = (
                    f"kept the largest of the disconnected pieces ({n0:,} faces, around ({at(c0)}) mm), dropped "
                    f"{len(sizes)} over half its size"
                )
            rest = "; ".join(f"{n:,} faces around ({at(c)}) mm" for n, c in self.large_pieces_removed)
            out.append(
                f"warning: {name}: {what} ({rest}); if the vessel wanted is another piece, cut the mesh down to it"
            )
        if self.crossing_edges:
            sample = "" if self.edges_tested >= self.edges_total else f" of {self.edges_tested:,} tested"
            out.append(
                f"warning: {name}: the surface intersects itself ({self.crossing_edges:,} edges{sample} pass "
                f"through another face, e.g. at ({at(self.crossing_at)}) mm), so inside and outside are "
                "ambiguous there; repair the segmentation in a mesh editor"
            )
        return tuple(out)

    def summary(self) -> str:
        """One line, e.g. ``"merged 12 duplicate vertices, dropped 3 degenerate faces, capped 5
        open ends (radius 4.1-12.3 mm)"``, or ``"no repair needed"``."""
        parts = []
        n = self.merged_vertices
        if n:
            parts.append(f"merged {n} duplicate vertices")
        if self.degenerate_faces:
            parts.append(f"dropped {self.degenerate_faces} degenerate faces")
        if self.duplicate_faces:
            parts.append(f"dropped {self.duplicate_faces} duplicate faces")
        if self.nonmanifold_edges_split:
            parts.append(f"split {self.nonmanifold_edges_split} non-manifold edges")
        if self.nonmanifold_faces_removed:
            parts.append(f"dropped {self.nonmanifold_faces_removed} faces at non-manifold edges")
        n_small = self.small_components_removed - len(self.large_pieces_removed)
        if n_small:
            parts.append(f"removed {n_small} small disconnected pieces")
        if self.large_pieces_removed:
            k = len(self.large_pieces_removed)
            parts.append(f"removed {k} large disconnected piece{'s' if k > 1 else ''} (see the warning)")
        if self.unreferenced_vertices:
            parts.append(f"removed {self.unreferenced_vertices} unreferenced vertices")
        if self.wall_faces_removed:
            parts.append(f"kept the lumen of a thick-walled model (dropped {self.wall_faces_removed} outer-wall faces)")
        if self.flipped_faces:
            parts.append(f"fixed the winding of {self.flipped_faces} faces")
        if self.inverted and not self.wall_faces_removed:  # a lumen wall always faces inward
            parts.append("turned the surface inside out (normals now outward)")
        if self.caps:
            r = [c.radius for c in self.caps]
            lo, hi = f"{min(r):.1f}", f"{max(r):.1f}"
            rad = lo if lo == hi else f"{lo}-{hi}"
            parts.append(f"capped {len(self.caps)} open end{'s' if len(r) > 1 else ''} (radius {rad} mm)")
        return ", ".join(parts) or "no repair needed"


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


def validate_mesh(vertices, faces, name: str = "mesh") -> None:
    """Reject inputs that no repair can turn into an aorta surface.

    Parameters
    ----------
    vertices : (V, 3) float, any units
    faces : (F, 3) int
    name : str
        File name for the messages.

    Raises
    ------
    JaxcathError
        No faces (a point cloud), face indices out of range, NaN/inf coordinates, or fewer
        than :data:`MIN_FACES` faces.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise JaxcathError(f"{name}: vertices have shape {v.shape}, expected (V, 3); export the mesh again")
    if f.size == 0:
        raise JaxcathError(
            f"{name}: has no faces, only {len(v)} points (a point cloud); export the lumen as a triangle surface mesh"
        )
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise JaxcathError(
            f"{name}: faces have shape {f.shape} and type {f.dtype}, expected (F, 3) integers; export the mesh again"
        )
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= len(v):
        raise JaxcathError(
            f"{name}: face indices out of range (they run {lo}..{hi} but there are "
            f"{len(v)} vertices); the file is damaged, export it again"
        )
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise JaxcathError(
            f"{name}: {int(bad.sum())} of {len(v)} vertices have NaN or infinite "
            "coordinates; fix the mesh or export it again"
        )
    if len(f) < MIN_FACES:
        raise JaxcathError(
            f"{name}: only {len(f)} faces; an aorta surface needs at least {MIN_FACES}, export a finer mesh"
        )


# --------------------------------------------------------------------------------------------
# the pipeline
# --------------------------------------------------------------------------------------------


def repair_mesh(vertices, faces, name: str = "mesh"):
    """Turn a segmented aorta surface into a closed, outward, consistently wound surface.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Any triangle surface that passed :func:`validate_mesh`: a soup, open vessel ends,
        flipped faces, specks, inside out, or a thick-walled vessel model.
    name : str
        File name for the messages.

    Returns
    -------
    vertices : (V', 3) float64, mm
    faces : (F', 3) int64
        Watertight: every edge shared by exactly two faces, wound consistently, normals
        outward (positive volume). The input's faces come first, then the caps.
    report : RepairReport

    Raises
    ------
    JaxcathError
        The surface cannot be closed (non-manifold or open edges remain, non-orientable).
    """
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    diag = bbox_diagonal(v)
    v, f, merged = merge_vertices(v, f, _MERGE_REL * diag)
    f, n_deg = drop_degenerate(v, f, (_AREA_REL * diag) ** 2)
    f, n_dup = drop_duplicates(f)
    v, f, n_unref = drop_unreferenced(v, f)
    if len(f) == 0:
        raise JaxcathError(f"{name}: no faces are left after dropping degenerate ones; export the mesh again")
    v, f, n_split = split_nonmanifold(v, f)
    f, n_nm = resolve_nonmanifold(f, len(v))
    f_all = f
    f, n_small = keep_largest(f, len(v))
    kept = large = ()
    if n_small:
        piece = lambda ids: (len(ids), v[np.unique(f_all[ids])].mean(axis=0))  # noqa: E731
        big = large_pieces(f_all, len(v))
        if len(big) > 1:
            kept, large = piece(big[0]), tuple(piece(ids) for ids in big[1:])
    v, f, _ = drop_unreferenced(v, f)
    f, flip = orient(f, len(v), name)
    n_in = len(f)
    v_c, f_c, caps, inverted = close_surface(v, f, name)
    flip = flip ^ inverted
    n_wall = 0
    lumen = lumen_of_wall(v_c, f_c, n_in, caps)
    if lumen is not None:
        # The lumen wall's outward side faces into the lumen: reverse it, drop the rest.
        f = f_c[:n_in][lumen][:, ::-1]
        flip = ~flip[lumen]
        n_wall = int((~lumen).sum())
        v, f, _ = drop_unreferenced(v_c, f)
        n_in = len(f)
        v_c, f_c, caps, again = close_surface(v, f, name)
        flip = flip ^ again
    check_closed(v_c, f_c, name)  # two faces on every edge: what check_watertight asks, and more
    n_cross, n_tested, n_edges, where = self_intersections(v_c, f_c[:n_in])  # caps left out
    n_flip = int(flip.sum())
    whole = n_flip > n_in / 2  # most faces reversed: the surface as a whole faced inward
    report = RepairReport(
        merged_vertices=merged,
        degenerate_faces=n_deg,
        duplicate_faces=n_dup,
        flipped_faces=n_in - n_flip if whole else n_flip,
        inverted=bool(whole),
        unreferenced_vertices=n_unref,
        small_components_removed=n_small,
        caps=cap_records(v_c, f_c, caps),
        nonmanifold_faces_removed=n_nm,
        wall_faces_removed=n_wall,
        nonmanifold_edges_split=n_split,
        kept_piece=kept,
        large_pieces_removed=large,
        crossing_edges=n_cross,
        edges_tested=n_tested,
        edges_total=n_edges,
        crossing_at=() if where is None else tuple(float(x) for x in where),
    )
    return v_c, f_c, report


def load_mesh(path, units: str = "auto"):
    """Read, validate, scale to mm and repair an aorta surface (what ``aorta.mesh=FILE`` uses).

    Parameters
    ----------
    path : str or Path
        Any format :func:`jaxcath.meshes.io.read_mesh` reads.
    units : {"auto", "mm", "cm", "m", "in"}
        See :func:`jaxcath.meshes.io.detect_units`.

    Returns
    -------
    vertices : (V, 3) float64, mm
    faces : (F, 3) int64
        Closed and outward (passes :func:`jaxcath.study.penetration.check_watertight`).
    report : RepairReport
    units_message : str
        One line saying which units were taken and why.

    Raises
    ------
    JaxcathError
        With a one-line message naming the file, for every unreadable or unusable input.
    """
    v, f, report, message, _ = load_mesh_scaled(path, units)
    return v, f, report, message


def load_mesh_scaled(path, units: str = "auto"):
    """:func:`load_mesh`, also returning the scale (float) from the file's units to mm, for a
    centre-line file given in the mesh's units."""
    path = Path(path)
    name = path.name or str(path)
    v, f = read_mesh(path)
    validate_mesh(v, f, name)
    # size the anatomy by the vertices faces use: a stray unreferenced vertex must not decide
    used = np.zeros(len(v), bool)
    used[f] = True  # the vertices faces use, in order (np.unique(f) sorts 3F indices)
    scale, _, message = detect_units(v[used], units, name)
    v, f, report = repair_mesh(v * scale, f, name)
    return v, f, report, message, scale
