"""The anatomy a sweep runs on: the built-in aorta, a patient mesh, or a SynthAorta case.

:func:`load_anatomy` turns an :class:`~jaxcath.config.AortaConfig` into an
:class:`~jaxcath.aorta.Aorta` in mm: it reads and repairs the mesh (:mod:`jaxcath.repair`),
takes or extracts the centre line (:mod:`jaxcath.centerline`), orders it from the access side
to the valve, resamples it at ``spacing_mm`` and checks that it lies inside the lumen. Every
step it took is recorded in ``Aorta.notes`` (and in the run folder's manifest).

Host-side numpy / trimesh / Open3D only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .aorta import Aorta, arc_length, builtin_aorta, resample_polyline
from .config import AortaConfig, seed_point
from .errors import JaxcathError

__all__ = ["load_anatomy", "anatomy_name", "check_centerline_inside", "spline_through"]

#: Most centre-line points that may lie outside the lumen (its ends touch the caps).
_MAX_OUTSIDE_FRACTION = 0.1


def anatomy_name(spec: str) -> str:
    """A short name for an anatomy spec: ``builtin``, ``synthaorta-2``, a file's stem."""
    if spec == "builtin" or spec.startswith("builtin:"):
        return spec.replace(":", "-")
    if spec.startswith("synthaorta:"):
        return f"synthaorta-{spec.rsplit('#', 1)[-1]}" if "#" in spec else "synthaorta"
    return Path(spec).stem


def load_anatomy(acfg: AortaConfig, mesh: str | None = None) -> Aorta:
    """The anatomy named by ``acfg`` (or by ``mesh``, which replaces ``acfg.mesh``).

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
    spec = acfg.mesh if mesh is None else mesh
    if spec == "builtin" or spec.startswith("builtin:"):
        seed = acfg.seed
        if spec != "builtin":
            try:
                seed = int(spec.split(":", 1)[1])
            except ValueError:
                raise JaxcathError(f"'{spec}': a built-in aorta is 'builtin' or 'builtin:SEED' (an integer)") from None
        a = builtin_aorta(seed=seed, spacing_mm=acfg.spacing_mm, mesh_spacing_mm=acfg.mesh_spacing_mm)
        return a if spec == "builtin" else Aorta(a.vertices, a.faces, a.centerline, anatomy_name(spec), a.radius,
                                                 source=spec, notes=(f"built-in aorta, seed {seed}",))
    notes: list[str] = []
    skeleton = caps = None
    if spec.startswith("synthaorta:"):
        from .synthaorta import parse_spec, read_synthaorta

        folder, case = parse_spec(spec)
        sa = read_synthaorta(folder, case)
        scale = {"auto": 1.0, "mm": 1.0, "m": 1000.0}[acfg.units]
        vertices, faces = sa.vertices * scale, sa.faces
        notes.append(f"{spec}: SynthAorta case {case}, {len(vertices):,} vertices, {len(faces):,} triangles (mm)")
        skeleton = sa.main_path * scale
        name = sa.name
    else:
        from .repair import load_mesh

        vertices, faces, report, units_msg = load_mesh(spec, acfg.units)
        notes += [units_msg, f"{Path(spec).name}: {report.summary()}"]
        caps = report.caps
        scale = None
        name = Path(spec).stem

    if acfg.centerline:
        cl = _read_centerline(acfg.centerline, acfg.units, vertices, scale)
        notes.append(f"centre line from {acfg.centerline} ({len(cl)} points, taken as ordered access -> valve)")
    elif skeleton is not None:
        cl = spline_through(skeleton)
        notes.append(f"centre line: the SynthAorta skeleton's main path ({len(skeleton)} nodes, descending end -> "
                     "root), interpolated by a cubic spline")
    else:
        from .centerline import extract_centerline

        res = extract_centerline(vertices, faces, start=seed_point("aorta.start", acfg.start),
                                 end=seed_point("aorta.end", acfg.end), spacing_mm=acfg.spacing_mm,
                                 name=name, caps=caps)
        cl = res.points
        notes.append(f"centre line extracted: {res.message}")
    cl = resample_polyline(cl, acfg.spacing_mm)
    if len(cl) < 5:
        raise JaxcathError(f"{name}: the centre line is {arc_length(cl)[-1]:.0f} mm long, too short for a catheter")
    n_out = check_centerline_inside(vertices, faces, cl, acfg.centerline or name)
    notes.append(f"centre line {arc_length(cl)[-1]:.0f} mm, {len(cl)} points at {acfg.spacing_mm} mm"
                 + (f", {n_out} end points on or outside the wall" if n_out else ", all inside the lumen"))
    return Aorta(vertices, faces, cl, name, source=spec, notes=tuple(notes))


def spline_through(nodes: np.ndarray, step_mm: float = 0.5) -> np.ndarray:
    """A dense (n, 3) polyline (mm) on the natural cubic spline through sparse nodes (m, 3): a
    skeleton's nodes are ~14 mm apart, and straight chords between them would put corners
    into the centre line the catheter is fitted to."""
    from scipy.interpolate import CubicSpline

    s = arc_length(nodes)
    keep = np.r_[True, np.diff(s) > 1e-9]
    spline = CubicSpline(s[keep], nodes[keep], bc_type="natural")
    return spline(np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step_mm)) + 1)))


def _read_centerline(path: str, units: str, vertices: np.ndarray, mesh_scale: float | None) -> np.ndarray:
    """A centre-line file in the mesh's units, converted to mm."""
    from .mesh_io import read_centerline

    raw = read_centerline(path)
    if units != "auto":
        return raw * (1000.0 if units == "m" else 1.0)
    if mesh_scale is not None:
        return raw * mesh_scale
    # auto: the scale (mm or m) that puts the centre line inside the mesh's bounding box
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    inside = [np.all((raw * s >= lo) & (raw * s <= hi), axis=1).mean() for s in (1.0, 1000.0)]
    return raw * (1000.0 if inside[1] > inside[0] else 1.0)


def check_centerline_inside(vertices: np.ndarray, faces: np.ndarray, centerline: np.ndarray, name: str) -> int:
    """Number of centre-line points outside the lumen; a one-line error if it is more than a few.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
    centerline : (M, 3) float, mm
    name : str
        The file the centre line came from, for the message.
    """
    from .penetration import AortaScene

    out = AortaScene(vertices, faces).outside(centerline)
    n = int(out.sum())
    if n > max(2, _MAX_OUTSIDE_FRACTION * len(centerline)):
        raise JaxcathError(f"{name}: {n} of {len(centerline)} centre-line points lie outside the aorta mesh; "
                           "check that the centre line belongs to this mesh and has the same units")
    return n
