"""The built-in aorta: a procedural adult aorta with the seed paper's centre-line length.

The seed paper reconstructs the aorta lumen from a CT scan and restricts the centre
line to the path from the abdominal aorta to the aortic valve (445 mm, 113 points at
3.97 mm, Table II). :func:`builtin_aorta` procedurally generates an anatomically
plausible adult aorta with the same centre-line length and resolution, so that the
rest of the package can run without patient data. See ``docs/builtin_aorta.md``.

Coordinate convention (patient frame, mm): ``+z`` cranial (head), ``+x`` patient
left, ``+y`` anterior. The origin is the first centre-line point (abdominal aorta,
just above the iliac bifurcation).

Everything here is host-side numpy / scipy; no JAX.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator

from ..polyline import arc_length, interp_polyline, resample_polyline
from .aorta import Aorta

__all__ = ["builtin_aorta"]


_TARGET_LENGTH_MM = 445.0  # centre-line length, seed paper Table II
_EXTENSION_MM = 5.0  # tube extends beyond both centre-line ends
_ASCENDING_MM = 55.0  # valve -> brachiocephalic origin (end of the arch)
_MIN_ROC_MM = 27.0  # tortuosity is damped until the centre line is at least this straight
_ARCH_PLANE_DEG = 38.0  # rotation of the arch (control) plane about z from the sagittal plane


def _control_points() -> tuple[np.ndarray, int, int]:
    """Anatomical control points (K, 3) in mm, and the indices of the hiatus and isthmus.

    Abdominal aorta (L4 -> aortic hiatus at T12) rising in front of the lumbar spine
    (lordosis: moving posterior), descending thoracic aorta left of the spine
    (kyphosis), a non-planar arch turning from posterior-left to anterior-right in a
    plane rotated ``_ARCH_PLANE_DEG`` from the sagittal plane, and the ascending aorta
    going down (and slightly left and anterior) to the annulus.
    """
    th = np.deg2rad(_ARCH_PLANE_DEG)
    h = np.array([-np.sin(th), np.cos(th), 0.0])  # in-plane: posterior-left -> anterior-right
    n = np.array([np.cos(th), np.sin(th), 0.0])  # arch-plane normal (left-anterior)
    up = np.array([0.0, 0.0, 1.0])
    trunk = [  # abdominal (0..3) and descending thoracic (3..6)
        [0.0, 0.0, 8.0],
        [-2.0, -5.0, 50.0],
        [-4.0, -12.0, 100.0],
        [-5.0, -20.0, 148.0],
        [-2.0, -28.0, 190.0],
        [4.0, -34.0, 230.0],
        [10.0, -37.0, 265.0],
    ]
    top = np.array([14.0, -38.0, 300.0])  # top of the straight descending aorta (~T5)
    a, b = 35.0, 37.0  # arch half-width and height (mm); apex radius a^2/b ~ 33 mm
    s_amp, helix, lean = 5.0, 10.0, 4.0  # out-of-plane offsets along n (mm), see docs
    arch = []
    for phi in np.deg2rad([180.0, 150.0, 120.0, 90.0, 60.0, 30.0, 0.0]):
        t = (np.pi - phi) / np.pi
        # half-ellipse in the arch plane + S-shaped and helical out-of-plane offsets
        arch.append(
            top + a * (1 + np.cos(phi)) * h + b * np.sin(phi) * up + (s_amp * np.sin(2 * np.pi * t) + helix * t) * n
        )
    ascending = [
        top + (2 * a + du) * h + dw * up + (helix + k * lean) * n
        for k, (du, dw) in enumerate(((-2.0, -16.0), (-6.0, -32.0)), start=1)
    ]
    ctrl = np.array(trunk + arch + ascending)
    return ctrl - ctrl[0], 3, len(trunk) + 1  # isthmus: first arch point past the top


def _nominal_centerline() -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Natural cubic spline (chord-length parameter) through the control points.

    Returns
    -------
    points : (6001, 3) mm
        Dense samples of the untortuous centre line.
    s : (6001,) mm
        Their arc length.
    marks : dict
        Arc-length fractions (0..1) of the landmarks ``hiatus`` (end of the abdominal
        aorta), ``top`` (top of the straight descending aorta) and ``isthmus`` (end of the
        descending thoracic aorta, start of the arch).
    """
    ctrl, i_hiatus, i_isthmus = _control_points()
    knot = arc_length(ctrl)
    u = np.linspace(0.0, knot[-1], 6001)
    points = CubicSpline(knot, ctrl, bc_type="natural")(u)
    s = arc_length(points)
    frac = np.interp(knot, u, s) / s[-1]
    marks = {"hiatus": frac[i_hiatus], "top": frac[i_isthmus - 1], "isthmus": frac[i_isthmus]}
    return points, s, {k: float(v) for k, v in marks.items()}


def _landmarks_mm() -> dict[str, float]:
    """Nominal arc length (mm from the access end) of the built-in segment boundaries."""
    marks = _nominal_centerline()[2]
    out = {k: v * _TARGET_LENGTH_MM for k, v in marks.items()}
    out["brachiocephalic"] = _TARGET_LENGTH_MM - _ASCENDING_MM
    out["valve"] = _TARGET_LENGTH_MM
    return out


def _radius_profile(s: np.ndarray, length: float, s_hiatus: float, s_isthmus: float) -> np.ndarray:
    """Lumen radius (mm) at arc length ``s`` (mm) from the access end; shape of ``s``."""
    s_bct = length - _ASCENDING_MM  # brachiocephalic origin
    knots = np.array(
        [
            (0.0, 9.0),  # infrarenal abdominal aorta
            (s_hiatus, 10.5),  # aortic hiatus (diaphragm)
            (0.5 * (s_hiatus + s_isthmus), 11.2),  # mid descending thoracic
            (s_isthmus, 11.8),  # isthmus
            (0.5 * (s_isthmus + s_bct), 13.0),  # transverse arch
            (s_bct, 14.5),  # proximal arch / brachiocephalic origin
            (length - 30.0, 15.5),  # mid ascending aorta
            (length - 20.0, 15.0),  # sino-tubular junction
            (length - 10.0, 16.5),  # sinuses of Valsalva
            (length, 12.0),  # annulus
        ]
    )
    return PchipInterpolator(knots[:, 0], knots[:, 1])(np.clip(s, 0.0, length))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _rmf(points: np.ndarray, tangents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-minimising frames by double reflection (Wang et al. 2008, ACM TOG 27(1)).

    Parameters
    ----------
    points, tangents : (n, 3)
        Curve samples and unit tangents.

    Returns
    -------
    n1, n2 : (n, 3)
        Unit normals with ``n1 x n2 = tangent`` (right-handed, no twist).
    """
    n1 = np.empty_like(points)
    t0 = tangents[0]
    ref = np.eye(3)[np.argmin(np.abs(t0))]
    r = ref - (ref @ t0) * t0
    n1[0] = r / np.linalg.norm(r)
    for i in range(len(points) - 1):
        v1 = points[i + 1] - points[i]
        c1 = v1 @ v1
        if c1 == 0.0:
            n1[i + 1] = n1[i]
            continue
        r_l = n1[i] - (2.0 / c1) * (v1 @ n1[i]) * v1
        t_l = tangents[i] - (2.0 / c1) * (v1 @ tangents[i]) * v1
        v2 = tangents[i + 1] - t_l
        c2 = v2 @ v2
        r_n = r_l - (2.0 / c2) * (v2 @ r_l) * v2 if c2 > 0 else r_l
        r_n -= (r_n @ tangents[i + 1]) * tangents[i + 1]
        n1[i + 1] = r_n / np.linalg.norm(r_n)
    return n1, np.cross(tangents, n1)


def _curvature(points: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (n, 3) and curvature (n,) in 1/mm of a densely sampled smooth curve."""
    d1 = np.gradient(points, s, axis=0)
    t = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    return t, np.linalg.norm(np.gradient(t, s, axis=0), axis=1)


def _stitch(outer: np.ndarray, inner: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangulate the annulus between two concentric rings of vertex ids.

    Both rings start at angle 0 and are uniformly spaced, counter-clockwise about the
    cap axis; triangles are counter-clockwise too (normal along the axis).
    """
    na, nb = len(outer), len(inner)
    tris, i, j = [], 0, 0
    while i < na or j < nb:
        if j == nb or (i < na and (i + 1) / na <= (j + 1) / nb):
            tris.append((outer[i], outer[(i + 1) % na], inner[j % nb]))
            i += 1
        else:
            tris.append((outer[i % na], inner[(j + 1) % nb], inner[j]))
            j += 1
    return tris


def _cap(center, n1, n2, radius, ring_ids, n_first, spacing, flip):
    """Planar disk cap inside an end ring: concentric rings, then a fan.

    Parameters
    ----------
    center, n1, n2 : (3,)
        Cap centre (mm) and the ring frame (unit vectors, ``n1 x n2`` = cap axis).
    radius : float, mm
        Ring radius.
    ring_ids : (N,) int
        Vertex ids of the end ring, at angles ``2 pi j / N`` in the (n1, n2) frame.
    n_first : int
        Id of the first new vertex.
    spacing : float, mm
        Radial spacing of the concentric rings.
    flip : bool
        False: normals along ``n1 x n2``; True: opposite.

    Returns
    -------
    vertices : (k, 3) float64, mm
    triangles : (f, 3) int64
    """
    n_around = len(ring_ids)
    n_rings = max(1, int(np.ceil(radius / spacing)))
    verts, tris, outer, nxt = [], [], np.asarray(ring_ids), n_first
    for k in range(n_rings - 1, 0, -1):
        m = max(6, int(round(n_around * k / n_rings)))
        a = 2 * np.pi * np.arange(m) / m
        rk = radius * k / n_rings
        verts.append(center + rk * (np.cos(a)[:, None] * n1 + np.sin(a)[:, None] * n2))
        inner = np.arange(nxt, nxt + m)
        tris += _stitch(outer, inner)
        outer, nxt = inner, nxt + m
    verts.append(center[None])
    tris += [(outer[j], outer[(j + 1) % len(outer)], nxt) for j in range(len(outer))]
    tris = np.array(tris, dtype=np.int64)
    return np.concatenate(verts), (tris[:, ::-1] if flip else tris)


def builtin_aorta(seed: int = 0, spacing_mm: float = 3.97, mesh_spacing_mm: float = 0.6) -> Aorta:
    """Procedurally generated adult aorta, abdominal aorta to aortic valve.

    Parameters
    ----------
    seed : int
        Seed of ``np.random.default_rng`` driving the mild tortuosity (deterministic).
    spacing_mm : float, mm
        Centre-line resolution; the default gives 113 points over 445 mm (seed paper).
    mesh_spacing_mm : float, mm
        Surface resolution: ring spacing along the centre line and vertex spacing around
        the mean circumference (default ~100,000 vertices).

    Returns
    -------
    Aorta
        ``centerline`` (M, 3) mm from just above the iliac bifurcation to the annulus,
        total length 445 mm; ``radius`` (M,) mm lumen radius; closed, outward-wound tube
        surface extending 5 mm beyond both centre-line ends, closed by planar caps.
        Coordinates: mm, +z cranial, +x patient left, +y anterior, origin at the first
        centre-line point.
    """
    if not (spacing_mm > 0 and mesh_spacing_mm > 0):
        raise ValueError("spacing_mm and mesh_spacing_mm must be > 0")
    rng = np.random.default_rng(seed)
    base, s0, marks = _nominal_centerline()
    t0, _ = _curvature(base, s0)
    e1, e2 = _rmf(base, t0)

    # seed-driven tortuosity: 3 sine modes in each normal direction, damped in the arch
    # and ascending aorta (which are anatomically stiffer and already strongly curved)
    wavelength = rng.uniform(90.0, 200.0, size=(2, 3))
    amplitude = rng.uniform(0.6, 1.6, size=(2, 3))
    phase = rng.uniform(0.0, 2 * np.pi, size=(2, 3))
    modes = (amplitude[..., None] * np.sin(2 * np.pi * s0 / wavelength[..., None] + phase[..., None])).sum(
        axis=1
    )  # (2, n)
    s_isth = marks["isthmus"] * s0[-1]
    weight = 1.0 - 0.75 * _smoothstep((s0 - (s_isth - 40.0)) / 40.0)
    weight *= _smoothstep((s0[-1] - s0) / 30.0)  # keep the aortic root in place

    def bent(gain: float):
        pts = base + gain * weight[:, None] * (modes[0][:, None] * e1 + modes[1][:, None] * e2)
        s = arc_length(pts)
        pts = (pts - pts[0]) * (_TARGET_LENGTH_MM / s[-1])  # exact length, start at origin
        s = arc_length(pts)
        return (pts, s, *_curvature(pts, s))

    gain = 1.0
    pts, s, tangent, kappa = bent(gain)
    for _ in range(19):  # soften the modes until the tightest bend is wide enough (20 tries in all)
        if 1.0 / kappa.max() >= _MIN_ROC_MM:
            break
        gain *= 0.8
        pts, s, tangent, kappa = bent(gain)
    length = s[-1]
    s_hiatus, s_isthmus = marks["hiatus"] * length, marks["isthmus"] * length

    centerline = resample_polyline(pts, spacing_mm)
    s_cl = np.linspace(0.0, length, len(centerline))  # arc length of each point along pts
    radius = _radius_profile(s_cl, length, s_hiatus, s_isthmus)

    # ring stations: along the curve, plus straight 5 mm extensions at both ends
    n_ext = max(1, int(np.ceil(_EXTENSION_MM / mesh_spacing_mm)))
    ext = np.linspace(0.0, _EXTENSION_MM, n_ext + 1)[1:]
    s_mid = np.linspace(0.0, length, max(1, int(round(length / mesh_spacing_mm))) + 1)
    s_st = np.concatenate([-ext[::-1], s_mid, length + ext])
    tan = interp_polyline(tangent, s, np.clip(s_st, 0.0, length))
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    cen = interp_polyline(pts, s, np.clip(s_st, 0.0, length))
    cen += np.minimum(s_st, 0.0)[:, None] * tangent[0] + np.maximum(s_st - length, 0.0)[:, None] * tangent[-1]
    r_st = _radius_profile(s_st, length, s_hiatus, s_isthmus)
    if np.any(r_st * np.interp(np.clip(s_st, 0, length), s, kappa) >= 0.9):
        raise RuntimeError("lumen radius too close to the radius of curvature")
    n1, n2 = _rmf(cen, tan)

    n_around = max(16, int(round(2 * np.pi * r_st.mean() / mesh_spacing_mm)))
    ang = 2 * np.pi * np.arange(n_around) / n_around
    circ = np.cos(ang)[None, :, None] * n1[:, None] + np.sin(ang)[None, :, None] * n2[:, None]
    verts = (cen[:, None] + r_st[:, None, None] * circ).reshape(-1, 3)
    n_st = len(s_st)
    ids = np.arange(n_st * n_around).reshape(n_st, n_around)
    lo, hi = ids[:-1], ids[1:]  # quad (lo_j, lo_j+1, hi_j+1, hi_j) -> two outward triangles
    lo1, hi1 = np.roll(lo, -1, axis=1), np.roll(hi, -1, axis=1)
    faces = np.concatenate([np.stack([lo, lo1, hi], -1).reshape(-1, 3), np.stack([lo1, hi1, hi], -1).reshape(-1, 3)])
    v_all, f_all = [verts], [faces]
    nv = len(verts)
    for end, flip in ((0, True), (-1, False)):  # outward normals: -t at start, +t at valve
        cv, cf = _cap(cen[end], n1[end], n2[end], r_st[end], ids[end], nv, mesh_spacing_mm, flip)
        v_all.append(cv)
        f_all.append(cf)
        nv += len(cv)
    faces_all = np.concatenate(f_all).astype(np.int64)
    return Aorta(
        vertices=np.concatenate(v_all),
        faces=faces_all,
        centerline=centerline,
        name=f"builtin_aorta(seed={seed})",
        radius=radius,
        end_faces=np.arange(len(faces), len(faces_all)),  # the two end disks: not wall
    )
