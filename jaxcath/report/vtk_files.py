"""VTK XML files of a run folder, for ParaView and 3D Slicer (``.vtp``, ``.pvd``).

* ``aorta.vtp``: the lumen surface the sweep used, with a contact map of the top
  configurations as point data (:func:`contact_map`);
* ``centerline.vtp``: the centre line as one polyline with VMTK's point-data names
  (``MaximumInscribedSphereRadius``, ``Abscissas``, ``FrenetTangent``,
  ``ParallelTransportNormals``);
* ``catheters/<name>.pvd`` and ``catheters/<name>/<name>_<k>.vtp``: the catheter centre line of
  each top configuration at every position, as a ParaView time series (time step k = the k-th
  position along the path).

Only the ``cfg.output.top`` best configurations are posed, with the same host-side pieces
the sweep's eq. (10) uses (:func:`jaxcath.study.penetration.pose_and_screen` and
:class:`jaxcath.meshes.scene.AortaScene`), so writing stays fast for any sweep size.
Lengths are in mm, in the frame the sweep used.
"""

from __future__ import annotations

from pathlib import Path
from typing import TypedDict
from xml.sax.saxutils import quoteattr

import numpy as np

from ..meshes.scene import AortaScene
from ..meshes.vtk_xml import write_vtp
from ..polyline import arc_length
from ..study.penetration import posed_candidates

__all__ = ["write_vtk_files", "contact_map", "contacts_of", "top_configurations", "centerline_frame", "write_pvd"]

#: The chunk :func:`jaxcath.study.blocks.catheter_points` computes centre lines in (its default).
_POINTS_CHUNK = 4096


class _Encoding(TypedDict):
    encoding: str
    compress: bool


#: How the run folder's .vtp files are encoded: raw appended data, zlib compressed (what
#: VTK's own writer does by default).
_ENCODING: _Encoding = {"encoding": "appended", "compress": True}


def top_configurations(result) -> np.ndarray:
    """Indices of the ``cfg.output.top`` best configurations (``scores.order``) that have at
    least one position, best first."""
    counts = np.bincount(np.asarray(result.c, np.int64), minlength=result.batch.actuator_length.shape[0])
    order = [int(i) for i in result.scores.order if counts[i] > 0]
    return np.asarray(order[: result.cfg.output.top], np.int64)


def contact_map(
    scene: AortaScene, vertices: np.ndarray, mask: np.ndarray, inside: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Where a batch of posed catheter meshes touches the wall, per aorta-mesh vertex.

    A catheter vertex outside the aorta wall is assigned to its nearest aorta-mesh vertex (eq.
    10's correspondence, ``distance="vertex"``); a vertex past a vessel end touches no wall.

    Parameters
    ----------
    scene : AortaScene
        The aorta surface (A vertices, mm).
    vertices : (B, V, 3) float, mm
        B posed catheter meshes.
    mask : (B, V) bool
        Real (unpadded) vertices.
    inside : (B, V) bool, optional
        Vertices already known to be inside (a conservative screen); not ray-cast.

    Returns
    -------
    count : (A,) int64
        How many of the B meshes have at least one outside vertex whose nearest aorta vertex
        is this one.
    depth : (A,) float64, mm
        The largest distance from such an outside vertex to this aorta vertex (0 where none).
    """
    vertices = np.asarray(vertices, np.float64)
    B, V, _ = vertices.shape
    sel = np.asarray(mask, bool) & np.all(np.isfinite(vertices), axis=-1)
    if inside is not None:
        sel &= ~np.asarray(inside, bool)
    flat = np.flatnonzero(sel)
    return contacts_of(scene, vertices.reshape(-1, 3)[flat], flat // V)


def contacts_of(scene: AortaScene, points: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`contact_map` from the candidate vertices alone: ``points`` (m, 3) mm, each of mesh
    ``rows`` (m,); every other vertex is known to be inside."""
    A = len(scene.vertices)
    count, depth = np.zeros(A, np.int64), np.zeros(A)
    out = scene.outside_wall(points)  # past a vessel end: not wall contact
    if not out.any():
        return count, depth
    d, near = scene.tree.query(np.asarray(points[out], np.float64), workers=-1)
    pairs = np.unique(np.asarray(rows, np.int64)[out] * A + near)  # one count per (mesh, aorta vertex)
    count += np.bincount(pairs % A, minlength=A)
    np.maximum.at(depth, near, d)
    return count, depth


def posed_contact_map(result, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`contact_map` summed (count) and maximised (depth) over problems ``idx`` (n,),
    posed as :func:`jaxcath.study.penetration.penetrate` poses them: fixed-size chunks of
    ``penetration.chunk_vertices // V`` meshes (padded with the first), one compiled program."""
    cfg, batch, aorta = result.cfg, result.batch, result.aorta
    scene = aorta.scene()
    A = len(scene.vertices)
    count, depth = np.zeros(A, np.int64), np.zeros(A)
    if len(idx) == 0:
        return count, depth
    rows = np.unique(np.asarray(result.c, np.int64)[idx])  # only the configurations posed
    c = np.asarray(result.c, np.int64)[idx]
    cl = np.asarray(aorta.centerline, np.float64)
    for _, pts, mesh_rows, _ in posed_candidates(
        cfg.penetration,
        scene,
        result.mesh_batch(rows),
        batch,
        c,
        cl[np.asarray(result.j, np.int64)[idx]],
        np.asarray(result.q)[idx],
        np.asarray(result.w)[idx],
        cfg.fit.array_dtype,
        cl,
        mesh_index=np.searchsorted(rows, c),
    ):
        k, d = contacts_of(scene, pts, mesh_rows)
        count += k
        np.maximum(depth, d, out=depth)
    return count, depth


def centerline_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents and parallel-transported normals of a polyline (as VMTK's
    ``vmtkcenterlinegeometry`` and ``vmtkcenterlineattributes`` give them).

    Parameters
    ----------
    points : (M, 3) float, mm

    Returns
    -------
    tangent : (M, 3) float64
        Central differences in arc length (one-sided at the ends), normalised.
    normal : (M, 3) float64
        A unit normal at the first point (perpendicular to the tangent, in the plane of the
        least-aligned coordinate axis), carried along by the rotation that takes each tangent
        to the next (rotation-minimising: no twist about the tangent).
    """
    p = np.asarray(points, np.float64)
    M = len(p)
    t = np.zeros((M, 3))
    n = np.zeros((M, 3))
    if M == 0:
        return t, n
    if M == 1:
        return np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]])
    s = arc_length(p)
    keep = np.concatenate([[True], np.diff(s) > 0])  # repeated points share their neighbour's tangent
    ps, ss = p[keep], s[keep]
    grad = np.gradient(ps, ss, axis=0, edge_order=1) if len(ps) > 1 else np.array([[0.0, 0.0, 1.0]])
    t = grad[np.cumsum(keep) - 1]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    axis = np.eye(3)[np.argmin(np.abs(t[0]))]
    n0 = axis - np.dot(axis, t[0]) * t[0]
    n[0] = n0 / np.linalg.norm(n0)
    for i in range(1, M):
        a, b = t[i - 1], t[i]
        k = np.cross(a, b)
        sin, cos = np.linalg.norm(k), float(np.dot(a, b))
        x = n[i - 1]
        if sin > 1e-12:  # Rodrigues: rotate about a x b by the angle between the tangents
            k = k / sin
            x = x * cos + np.cross(k, x) * sin + k * np.dot(k, x) * (1.0 - cos)
        x = x - np.dot(x, b) * b  # stay exactly perpendicular to the tangent
        n[i] = x / np.linalg.norm(x)
    return t, n


def write_pvd(path: Path, files: list[str], timesteps) -> Path:
    """A ParaView data collection (``.pvd``): one ``<DataSet>`` per file, ``files`` relative
    to the .pvd's folder, at the given time steps."""
    rows = "".join(
        f'    <DataSet timestep="{t}" group="" part="0" file={quoteattr(f)}/>\n' for t, f in zip(timesteps, files)
    )
    Path(path).write_text(
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
        f'byte_order="LittleEndian">\n  <Collection>\n{rows}  </Collection>\n</VTKFile>\n'
    )
    return Path(path)


def _write_aorta(result, top: np.ndarray, path: Path) -> Path:
    idx = np.nonzero(np.isin(np.asarray(result.c), top))[0]
    count, depth = posed_contact_map(result, idx)
    write_vtp(
        path,
        result.aorta.vertices,
        result.aorta.faces,
        point_data={"contact_count": count, "contact_depth_max_mm": depth},
        **_ENCODING,
    )
    return path


def _write_centerline(result, path: Path) -> Path:
    a = result.aorta
    cl = np.asarray(a.centerline, np.float64)
    radius = np.asarray(a.radius, np.float64) if a.radius is not None else a.scene().inscribed_radius(cl)
    t, n = centerline_frame(cl)
    write_vtp(
        path,
        cl,
        lines=[np.arange(len(cl))] if len(cl) > 1 else None,
        point_data={
            "MaximumInscribedSphereRadius": radius,
            "Abscissas": arc_length(cl),
            "FrenetTangent": t,
            "ParallelTransportNormals": n,
        },
        **_ENCODING,
    )
    return path


def _catheter_points(result, idx: np.ndarray) -> np.ndarray:
    """``result.catheter_points(idx)`` (n, P, 3) mm, asked for in a batch of the size the run
    folder's ``trajectories.npz`` already used (``min(4096, N)`` problems, padded with the
    first), so no new program is compiled."""
    B = min(_POINTS_CHUNK, result.n_problems)
    if result.points is not None or len(idx) == 0 or len(idx) >= B:
        return result.catheter_points(idx)
    return result.catheter_points(np.concatenate([idx, np.full(B - len(idx), idx[0])]))[: len(idx)]


def _catheter_arc(batch, ci: int) -> np.ndarray:
    """(P,) mm: arc length of each centre-line sample of configuration ``ci`` from the
    catheter's proximal end (parts' starts plus the arc within the part)."""
    starts = np.concatenate([[0.0], np.cumsum(batch.part_length[ci])[:-1]])
    return starts[batch.sample_part[ci]] + batch.sample_s[ci]


def _write_catheters(result, top: np.ndarray, folder: Path) -> list[Path]:
    batch = result.batch
    c, j = np.asarray(result.c, np.int64), np.asarray(result.j, np.int64)
    s_cl = arc_length(np.asarray(result.aorta.centerline, np.float64))
    written = []
    if len(top) == 0:
        return written
    folder.mkdir(exist_ok=True)
    per = [np.nonzero(c == ci)[0] for ci in top]
    per = [idx[np.argsort(j[idx], kind="stable")] for idx in per]  # position order along the path
    points = _catheter_points(result, np.concatenate(per))
    at = 0
    for ci, idx in zip(top, per):
        name = str(batch.names[ci])
        sub = folder / name
        sub.mkdir(exist_ok=True)
        arc = _catheter_arc(batch, ci)
        files = []
        for k, i in enumerate(idx):
            p = points[at + k]
            ok = np.all(np.isfinite(p), axis=1)
            f = sub / f"{name}_{k}.vtp"
            write_vtp(
                f,
                p[ok],
                lines=[np.arange(int(ok.sum()))] if ok.sum() > 1 else None,
                point_data={"arc_length_mm": arc[ok]},
                field_data={
                    "penetration_mm2": np.float64(result.penetration[i]),
                    "n_outside": np.int64(result.n_outside[i]),
                    "status": np.int64(result.status[i]),
                    "position_index": np.int64(j[i]),
                    "position_mm": np.float64(s_cl[j[i]]),
                },
                **_ENCODING,
            )
            files.append(f)
        at += len(idx)
        written += files
        written.append(write_pvd(folder / f"{name}.pvd", [f"{name}/{f.name}" for f in files], range(len(files))))
    return written


def write_vtk_files(result, folder) -> list[Path]:
    """Write ``aorta.vtp``, ``centerline.vtp`` and ``catheters/`` into a run folder.

    Parameters
    ----------
    result : SweepResult
        A sweep's result (:class:`jaxcath.study.sweep.SweepResult`).
    folder : str or Path
        The (staging) run folder; created if missing.

    Returns
    -------
    list of Path
        Every file written: ``aorta.vtp`` (point data ``contact_count``, int, and
        ``contact_depth_max_mm``, mm, over every position of the top ``cfg.output.top``
        configurations), ``centerline.vtp`` (point data ``MaximumInscribedSphereRadius`` mm,
        ``Abscissas`` mm, ``FrenetTangent`` and ``ParallelTransportNormals`` (3 components)),
        then per top configuration its catheter files ``catheters/<name>/<name>_<k>.vtp`` (k
        the position's order along the path; point data ``arc_length_mm``, field data
        ``penetration_mm2``, ``n_outside``, ``status``, ``position_index``, ``position_mm``)
        and its time series ``catheters/<name>.pvd``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    top = top_configurations(result)
    out = [_write_aorta(result, top, folder / "aorta.vtp"), _write_centerline(result, folder / "centerline.vtp")]
    return out + _write_catheters(result, top, folder / "catheters")
