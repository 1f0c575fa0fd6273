"""The anatomy a sweep runs on: the built-in aorta, a patient mesh, or a SynthAorta case.

:func:`load_anatomy` turns an :class:`~jaxcath.config.AortaConfig` into an
:class:`~jaxcath.anatomy.aorta.Aorta` in mm: it reads and repairs the mesh (:mod:`jaxcath.meshes.repair`),
takes or extracts the centre line (:mod:`jaxcath.anatomy.centerline`), orders it from the access side
to the valve, resamples it at ``spacing_mm`` and checks that it lies inside the lumen. Every
step it took is recorded in ``Aorta.notes`` (and in the run folder's manifest).

Host-side numpy / trimesh / Open3D only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..config import AortaConfig, seed_point
from ..errors import JaxcathError
from ..meshes.io import detect_units, read_centerline
from ..meshes.repair import load_mesh_scaled
from ..meshes.scene import AortaScene
from ..polyline import arc_length, resample_polyline
from .aorta import Aorta
from .builtin import builtin_aorta
from .centerline import extract_centerline, valve_votes, width_near_start
from .synthaorta import parse_spec, read_synthaorta
from .transform import transform_anatomy
from .vessel_ends import end_faces

__all__ = [
    "Surface",
    "load_surface",
    "load_estimate",
    "load_anatomy",
    "orient_centerline",
    "anatomy_name",
    "check_centerline_inside",
    "spline_through",
]

#: Seconds to load a mesh file (read, repair, vessel ends, centre line, scene): fixed + per face,
#: a linear fit to benchmarks/mesh_loading.py on 2 cores (0.2 M faces 8.8 s, 2 M faces 45 s).
LOAD_S_FIXED = 5.0
LOAD_S_PER_FACE = 20e-6
#: Meshes estimated to load faster than this get no announcement.
_ANNOUNCE_S = 10.0

#: Centre-line points at each end that may lie on or just outside the wall (they touch the caps);
#: every other point must be inside the lumen.
_END_POINTS = 2


def anatomy_name(spec: str) -> str:
    """A short name for an anatomy spec: ``builtin``, ``synthaorta-2``, a file's stem."""
    if spec == "builtin" or spec.startswith("builtin:"):
        return spec.replace(":", "-")
    if spec.startswith("synthaorta:"):
        return f"synthaorta-{spec.rsplit('#', 1)[-1]}" if "#" in spec else "synthaorta"
    return Path(spec).stem


@dataclass(frozen=True)
class Surface:
    """A lumen surface in mm, as loaded (before the centre line).

    ``vertices`` (V, 3) float64 mm, ``faces`` (F, 3) int64 (watertight, outward); ``caps`` the
    repair's caps (None for a SynthAorta surface, whose ends are flat faces); ``scale`` from
    the file's units to mm; ``skeleton`` (n, 3) mm the SynthAorta main path (access -> root)
    or None; ``notes`` one line per step.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    caps: tuple | None
    scale: float
    skeleton: np.ndarray | None
    notes: tuple[str, ...]


def load_surface(spec: str, units: str = "auto") -> Surface:
    """Read a mesh file or ``synthaorta:PATH#N`` into a repaired surface in mm."""
    if spec.startswith("synthaorta:"):
        folder, case = parse_spec(spec)
        sa = read_synthaorta(folder, case)
        scale, _, units_msg = detect_units(sa.vertices, units, sa.name)  # the dataset is in mm
        return Surface(
            sa.vertices * scale,
            sa.faces,
            sa.name,
            None,
            scale,
            sa.main_path * scale,
            (f"{spec}: SynthAorta case {case}, {len(sa.vertices):,} vertices, {len(sa.faces):,} triangles", units_msg),
        )

    vertices, faces, report, units_msg, scale = load_mesh_scaled(spec, units)
    return Surface(
        vertices,
        faces,
        Path(spec).stem,
        tuple(report.caps),
        scale,
        None,
        (units_msg, f"{Path(spec).name}: {report.summary()}", *report.warnings(Path(spec).name)),
    )


def load_estimate(spec: str) -> str | None:
    """One line announcing a large mesh file before it is loaded, e.g. ``"loading big.stl:
    2,000,000 faces, about 45 s (reading, repair, centre line)"``, from its face count (a binary
    STL's header; an ASCII STL's size at ~250 bytes a face) and :data:`LOAD_S_PER_FACE`; None
    for other formats, a missing file, or an estimate under 10 s."""
    path = Path(spec)
    if path.suffix.lower() != ".stl" or not path.is_file():
        return None
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(84)
    count = int.from_bytes(head[80:84], "little") if len(head) == 84 else 0
    if size == 84 + 50 * count and count:
        what = f"{count:,} faces"
    else:
        count = size // 250
        what = f"about {count:,} faces (ASCII)"
    secs = LOAD_S_FIXED + LOAD_S_PER_FACE * count
    if secs < _ANNOUNCE_S:
        return None
    return f"loading {path.name}: {what}, about {secs:.0f} s (reading, repair, centre line)"


def check_spacing(centerline: np.ndarray, spacing_mm: float, name: str) -> None:
    """A centre line resampled at ``spacing_mm`` needs at least 5 points (a catheter's window,
    its direction and its neighbours); one line naming the key otherwise."""
    if len(centerline) < 5:
        length = arc_length(centerline)[-1]
        raise JaxcathError(
            f"aorta.spacing_mm={spacing_mm:g} leaves {len(centerline)} points on the {length:.0f} mm "
            f"centre line of {name}; at least 5 are needed, so use aorta.spacing_mm <= "
            f"{length / 4:.3g} (the paper: 3.97)"
        )


def load_anatomy(acfg: AortaConfig, mesh: str | None = None) -> Aorta:
    """The anatomy named by ``acfg`` (or by ``mesh``, which replaces ``acfg.mesh``), with
    ``acfg.scale`` and ``acfg.radius_scale`` applied (:func:`~jaxcath.anatomy.transform.transform_anatomy`).

    Parameters
    ----------
    acfg : AortaConfig
    mesh : str, optional
        ``"builtin"``, ``"builtin:SEED"``, a mesh file or ``"synthaorta:PATH#N"``.

    Returns
    -------
    Aorta
        Vertices in mm, watertight and outward; centre line (M, 3) mm from the access side to
        the valve at ``acfg.spacing_mm``; ``notes`` says what was done.
    """
    return transform_anatomy(_load(acfg, mesh), acfg.scale, acfg.radius_scale)


def _load(acfg: AortaConfig, mesh: str | None) -> Aorta:
    spec = acfg.mesh if mesh is None else mesh
    if spec == "builtin" or spec.startswith("builtin:"):
        seed = acfg.seed
        if spec != "builtin":
            try:
                seed = int(spec.split(":", 1)[1])
            except ValueError:
                raise JaxcathError(f"'{spec}': a built-in aorta is 'builtin' or 'builtin:SEED' (an integer)") from None
        a = builtin_aorta(seed=seed, spacing_mm=acfg.spacing_mm, mesh_spacing_mm=acfg.mesh_spacing_mm)
        check_spacing(a.centerline, acfg.spacing_mm, anatomy_name(spec))
        return (
            a
            if spec == "builtin"
            else replace(a, name=anatomy_name(spec), source=spec, notes=(f"built-in aorta, seed {seed}",))
        )

    surf = load_surface(spec, acfg.units)
    scene = AortaScene(surf.vertices, surf.faces)  # one ray-casting scene for both checks below
    notes = list(surf.notes)
    start, end = seed_point("aorta.start", acfg.start), seed_point("aorta.end", acfg.end)
    ends = None  # the vessel ends, where the centre-line search has found them already
    if acfg.centerline:
        raw = read_centerline(acfg.centerline)
        cl = raw * surf.scale  # the mesh's units, as decided or given (meshes.io.UNIT_MM)
        if arc_length(cl)[-1] < 10.0:
            raise JaxcathError(
                f"{Path(acfg.centerline).name}: the centre line is {arc_length(cl)[-1]:.2g} mm long; "
                "give at least a few cm of the aorta's centre line"
            )
        cl, how = orient_centerline(scene, cl)
        notes.append(f"centre line from {acfg.centerline} ({len(cl)} points; {how})")
    elif surf.skeleton is not None and start is None:
        cl = spline_through(surf.skeleton)
        notes.append(
            f"centre line: the SynthAorta skeleton's main path ({len(surf.skeleton)} nodes, descending "
            "end -> root), interpolated by a cubic spline"
        )
    else:
        res = extract_centerline(
            surf.vertices, surf.faces, start=start, end=end, spacing_mm=acfg.spacing_mm, name=surf.name, caps=surf.caps
        )
        cl, ends = res.points, res.ends
        notes.append(f"centre line extracted: {res.message}")
    cl = resample_polyline(cl, acfg.spacing_mm)
    check_spacing(cl, acfg.spacing_mm, surf.name)
    n_out = check_centerline_inside(scene, cl, Path(acfg.centerline).name or surf.name)
    notes.append(
        f"centre line {arc_length(cl)[-1]:.0f} mm, {len(cl)} points at {acfg.spacing_mm} mm"
        + (f", {n_out} end points on or outside the wall" if n_out else ", all inside the lumen")
    )
    return Aorta(
        surf.vertices,
        surf.faces,
        cl,
        surf.name,
        source=spec,
        notes=tuple(notes),
        end_faces=end_faces(surf.vertices, surf.faces, surf.caps, ends),
    )


def orient_centerline(scene, centerline: np.ndarray) -> tuple[np.ndarray, str]:
    """A given centre line (M, 3) mm, reversed if the anatomy (an
    :class:`~jaxcath.study.penetration.AortaScene`) says it runs from the valve.

    Uses the arch and width cues of :func:`~jaxcath.anatomy.centerline.valve_votes` (the lumen radius
    2-12 mm in from each end, the sharpest turn) and reverses only when every cue that can
    tell says the first point is at the valve (VMTK, for one, usually seeds at the root).

    Returns
    -------
    centerline : (M, 3) float, mm, access side first
    how : str
        What was decided and why, for the notes.
    """
    dense = resample_polyline(centerline, 1.0)
    s = arc_length(dense)
    r = scene.inscribed_radius(dense)
    r0, r1 = width_near_start(r, s), width_near_start(r[::-1], s[-1] - s[::-1])
    votes, words = valve_votes(r0, r1, np.zeros(0), float(s[-1]), 0, dense)
    cast = [v for k, v in votes.items() if v is not None and k != "branches"]
    cues = "; ".join(w for w in words if not w.startswith("branches"))
    if cast and all(v == 0 for v in cast):
        return centerline[::-1].copy(), f"reversed: its first point is at the valve ({cues})"
    return centerline, f"taken in the order given, access side first ({cues})"


def spline_through(nodes: np.ndarray, step_mm: float = 0.5) -> np.ndarray:
    """A dense (n, 3) polyline (mm) on the natural cubic spline through sparse nodes (m, 3): a
    skeleton's nodes are ~14 mm apart, and straight chords between them would put corners
    into the centre line the catheter is fitted to."""
    from scipy.interpolate import CubicSpline

    s = arc_length(nodes)
    keep = np.r_[True, np.diff(s) > 1e-9]
    spline = CubicSpline(s[keep], nodes[keep], bc_type="natural")
    return spline(np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step_mm)) + 1)))


def check_centerline_inside(scene, centerline: np.ndarray, name: str) -> int:
    """Number of centre-line points outside the lumen; a one-line error if it is more than a few.

    Parameters
    ----------
    scene : AortaScene
        The lumen surface (mm).
    centerline : (M, 3) float, mm
    name : str
        The file the centre line came from, for the message.
    """
    out = scene.outside(centerline)
    n = int(out.sum())
    inner = out[_END_POINTS:-_END_POINTS]
    if inner.any() or n == len(out):
        raise JaxcathError(
            f"{name}: {n} of {len(centerline)} centre-line points lie outside the aorta mesh; "
            "check that the centre line belongs to this mesh and has the same units"
        )
    return n
