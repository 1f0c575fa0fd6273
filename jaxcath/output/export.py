"""``jaxcath export``: the catheter mesh of one configuration at one position of a run.

Export trusts nothing it reads. The run folder must be a finished one (not a staging folder
left by an interrupted run), its ``config.toml``, ``results.zarr``, ``trajectories.npz``,
``scores.csv`` and centre line must match the SHA-256 recorded in its ``manifest.json``
(:func:`~jaxcath.output.rundir.verify_files`: an edited or damaged file is refused), the arrays
must have the documented keys, types and shapes, and the pose must be finite. Every refusal
is one line; nothing is written.
"""

from __future__ import annotations

import difflib
import json
import zipfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..catheter.design import enumerate_configurations, pack_designs
from ..catheter.mesh import mesh_template, pose_mesh
from ..config import load_config
from ..errors import JaxcathError, one_line
from ..meshes.vtk_xml import write_vtp
from ..runtime import atomic_path
from .rundir import verify_files
from .staging import STAGING_PREFIX, is_live
from .store import read_store

__all__ = ["export_mesh", "verify_run"]

#: The arrays export reads, their dtype kinds and dimensions (C, J, ...).
_ARRAYS = {
    "names": ("U", 1),
    "position_index": ("i", 2),
    "valid": ("b", 2),
    "quaternion": ("f", 3),
    "bending_vector": ("f", 4),
    "points": ("f", 4),
}
#: Files a run folder must have for export: the config and the solutions (``trajectories.npz``,
#: or ``results.zarr`` and the centre line in a large run that has no npz).
_NEEDED = ("config.toml", "trajectories.npz")
_NEEDED_LARGE = ("config.toml", "results.zarr", "aorta_centerline.csv")
#: The file types ``jaxcath export`` writes (by suffix, case-insensitive).
EXPORT_SUFFIXES = (".ply", ".stl", ".vtp", ".glb")


def verify_run(run: Path) -> dict:
    """Check that ``run`` is a finished run folder whose files match its manifest; return the
    manifest. Raises a one-line :class:`JaxcathError` otherwise."""
    run = Path(run)
    if not run.is_dir():
        raise JaxcathError(f"'{run}' is not a run folder (no such folder)")
    if run.name.startswith(STAGING_PREFIX) or (run / ".owner").exists():
        state = "is still being written by a live run" if is_live(run) else "was left by an interrupted run"
        raise JaxcathError(
            f"'{run}' is a staging folder that {state}, not a finished run folder; export from the run folder itself"
        )
    needed = _NEEDED if (run / "trajectories.npz").is_file() or not (run / "results.zarr").is_dir() else _NEEDED_LARGE
    missing = [f for f in ("manifest.json", *needed) if not (run / f).exists()]
    if missing:
        raise JaxcathError(f"'{run}' is not a run folder (no {missing[0]})")
    try:
        manifest = json.loads((run / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise JaxcathError(
            f"{run / 'manifest.json'}: not valid JSON ({one_line(exc)}); the run folder is damaged, re-run the sweep"
        ) from None
    verify_files(run, manifest, "export needs the files as the run wrote them, re-run the sweep")
    return manifest


def _load_arrays(traj: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(traj, allow_pickle=False) as z:
            out = {k: z[k] for k in _ARRAYS}
    except KeyError as exc:
        raise JaxcathError(f"{traj}: no array {exc}; the file is damaged, re-run the sweep") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise JaxcathError(f"{traj}: cannot be read ({one_line(exc)}); the file is damaged, re-run the sweep") from None
    for key, (kind, ndim) in _ARRAYS.items():
        a = out[key]
        if a.dtype.kind != kind or a.ndim != ndim:
            raise JaxcathError(
                f"{traj}: '{key}' has dtype {a.dtype} and {a.ndim} dimensions, not what jaxcath "
                "writes; the file is damaged, re-run the sweep"
            )
    C = len(out["names"])
    J = out["position_index"].shape[1] if C else 0
    shapes = {"position_index": (C, J), "valid": (C, J), "quaternion": (C, J, 4)}
    for key, shape in shapes.items():
        if out[key].shape != shape:
            raise JaxcathError(f"{traj}: '{key}' has shape {out[key].shape}, expected {shape}; the file is damaged")
    if (
        out["bending_vector"].shape[:2] != (C, J)
        or out["bending_vector"].shape[3] != 2
        or out["points"].shape[:2] != (C, J)
        or out["points"].shape[3] != 3
    ):
        raise JaxcathError(f"{traj}: 'bending_vector' or 'points' has the wrong shape; the file is damaged")
    return out


def _load_store(run: Path) -> dict[str, np.ndarray]:
    """The arrays export needs from a run without ``trajectories.npz``: ``results.zarr`` and the
    centre line (a catheter's proximal end is its position's centre-line point)."""
    attrs, grids = read_store(run / "results.zarr")
    try:
        cl = np.loadtxt(run / "aorta_centerline.csv", delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise JaxcathError(
            f"{run / 'aorta_centerline.csv'}: cannot be read ({one_line(exc)}); the run folder is damaged"
        ) from None
    names = np.asarray(attrs.get("names", []), dtype=str)
    pos = grids["position_index"]
    if len(names) != pos.shape[0] or pos.max(initial=-1) >= len(cl):
        raise JaxcathError(
            f"{run / 'results.zarr'}: its names or positions do not match the run; the folder is damaged"
        )
    origin = np.where(pos[..., None] >= 0, cl[np.clip(pos, 0, None)], np.nan)
    return {
        "names": names,
        "position_index": pos,
        "valid": grids["valid"],
        "quaternion": grids["quaternion"],
        "bending_vector": grids["bending_vector"],
        "points": origin[:, :, None, :],
    }


def export_mesh(run: Path, name: str, position: int, output: Path) -> Path:
    """Write the posed catheter mesh (aorta frame, mm) of ``name`` at aorta point ``position``.

    Parameters
    ----------
    run : Path
        A run folder written by ``jaxcath sweep``.
    name : str
        Configuration name, as in ``scores.csv``.
    position : int
        Aorta centre-line point index ``j`` of the catheter's proximal end.
    output : Path
        ``.ply``, ``.stl``, ``.vtp`` (VTK XML PolyData, for ParaView and 3D Slicer) or ``.glb``
        (binary glTF) file.
    """
    import trimesh  # heavy: imported when a mesh is exported (import jaxcath does not load it)

    run, output = Path(run), Path(output)
    suffix = output.suffix.lower()
    if suffix not in EXPORT_SUFFIXES:
        raise JaxcathError(f"-o {output}: the file must end in .ply, .stl, .vtp or .glb")
    if output.is_dir():
        raise JaxcathError(f"-o {output}: is a folder; name a .ply, .stl, .vtp or .glb file")
    verify_run(run)
    cfg = load_config(run / "config.toml")
    z = _load_arrays(run / "trajectories.npz") if (run / "trajectories.npz").is_file() else _load_store(run)
    names = [str(n) for n in z["names"]]
    if name not in names:
        hint = difflib.get_close_matches(name, names, n=1)
        raise JaxcathError(
            f"--name: no configuration '{name}' in {run}" + (f" (did you mean '{hint[0]}'?)" if hint else "")
        )
    ci = names.index(name)
    pos, valid = z["position_index"][ci], z["valid"][ci]
    slots = np.nonzero(valid & (pos == position))[0]
    if len(slots) == 0:
        js = pos[valid]
        if len(js) == 0:
            raise JaxcathError(f"--position: {name} has no positions in {run} (longer than the aorta)")
        raise JaxcathError(f"--position: {name} has positions {js.min()}..{js.max()}, not {position}")
    k = slots[0]
    q, w, origin = z["quaternion"][ci, k], z["bending_vector"][ci, k], z["points"][ci, k, 0]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(origin)) and abs(np.linalg.norm(q) - 1) < 1e-3):
        raise JaxcathError(
            f"{run / 'trajectories.npz'}: the pose of {name} at position {position} is not finite "
            "or not a unit quaternion (this fit failed; see scores.csv's note column)"
        )
    config = {c.name: c for c in enumerate_configurations(cfg.components, cfg.design)}.get(name)
    if config is None:
        raise JaxcathError(
            f"{run / 'config.toml'}: its design has no configuration '{name}'; the run folder is "
            "inconsistent, re-run the sweep"
        )
    K = w.shape[0]
    b = pack_designs([config], cfg.design, n_actuators=K)
    w = np.where(b.actuator_mask[0][:, None], w, 0.0)  # absent actuator slots are NaN in the file
    if not np.all(np.isfinite(w)):
        raise JaxcathError(
            f"{run / 'trajectories.npz'}: the bending of {name} at position {position} is not finite "
            "(this fit failed; see scores.csv's note column)"
        )
    t = mesh_template(config, cfg.design.mesh_resolution_mm)
    f = lambda a: jnp.asarray(a, jnp.float32)
    # the same ring-based posing the sweep scored
    verts, _ = pose_mesh(
        f(q),
        f(origin),
        f(w),
        f(b.part_length[0]),
        jnp.asarray(b.part_actuator[0]),
        jnp.asarray(t.ring_part),
        f(t.ring_s),
        jnp.asarray(t.ring),
        f(t.radial),
    )
    verts = np.asarray(verts, np.float64)
    if not np.all(np.isfinite(verts)):
        raise JaxcathError(
            f"{run / 'trajectories.npz'}: the posed mesh of {name} at position {position} is not "
            "finite; nothing was written"
        )
    mesh = trimesh.Trimesh(verts, t.faces, process=False)
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(output) as tmp:
            if suffix == ".vtp":
                write_vtp(tmp, verts, t.faces, encoding="appended", compress=True)
            elif suffix == ".glb":
                glb = mesh.export(file_type="glb")
                assert isinstance(glb, bytes)  # a binary format (export is annotated dict | bytes | str)
                tmp.write_bytes(glb)
            else:
                mesh.export(tmp)
    except OSError as exc:
        raise JaxcathError(f"-o {output}: cannot write: {exc.strerror or exc}") from None
    return output
