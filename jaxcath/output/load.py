"""Reading a finished run folder back: :func:`load_run`.

The folder's ``config.toml`` gives the configurations and their padded designs, ``results.zarr``
the solutions, ``aorta.ply`` and ``aorta_centerline.csv`` the anatomy; the scores are
recomputed from the stored penetrations and bending vectors by eq. (11), so they are the
sweep's own to the last bit, and catheter points are recomputed on demand
(:meth:`~jaxcath.study.sweep.SweepResult.catheter_points`). The files it reads must match the
checksums in ``manifest.json`` first (:func:`~jaxcath.output.rundir.verify_files`): an edited
``config.toml`` (another ``score.alpha``) or a changed ``results.zarr`` would change the scores
and ranks silently.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..anatomy.aorta import Aorta
from ..config import load_config
from ..errors import JaxcathError
from ..fit.solution import STATUS_NAMES, Solutions
from ..study.stages import sweep_designs
from ..study.sweep import result_from_blocks
from .rundir import status_key, verify_files
from .staging import STAGING_PREFIX
from .store import STORE_NAME, read_store

__all__ = ["load_run"]


def load_run(folder: str | Path, verify: bool = True):
    """A finished run folder as a :class:`~jaxcath.study.sweep.SweepResult`.

    Parameters
    ----------
    folder : str or Path
        ``outputs/<run-id>`` (or a cohort's ``<patient>`` folder).
    verify : bool
        Check ``config.toml``, ``results.zarr``, ``trajectories.npz``, ``scores.csv`` and
        ``aorta_centerline.csv`` against ``manifest.json``'s checksums and refuse a mismatch in
        one line (:class:`JaxcathError` naming the file); False reads a folder edited on purpose
        as it is.

    Returns
    -------
    SweepResult
        ``cfg``, ``batch``, ``aorta``, every problem's solution and status, ``scores``;
        ``timings_s`` and the lane counts from ``manifest.json``.
    """
    import trimesh  # heavy: imported when a run is read back (import jaxcath does not load it)

    folder = Path(folder)
    if folder.name.startswith(STAGING_PREFIX):
        raise JaxcathError(
            f"{folder}: a staging folder of an unfinished run, not a run folder; finish (resume) it first"
        )
    for name in ("config.toml", "manifest.json", STORE_NAME, "aorta.ply", "aorta_centerline.csv"):
        if not (folder / name).exists():
            raise JaxcathError(f"{folder}: no {name}; not a finished jaxcath run folder (or one from an older version)")
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
    except ValueError as exc:
        raise JaxcathError(f"{folder / 'manifest.json'}: not valid JSON ({exc}); the folder is damaged") from None
    if verify:
        verify_files(folder, manifest, "re-run the sweep, or read it as it is with load_run(folder, verify=False)")
    cfg = load_config(folder / "config.toml", [])
    _configs, batch, _space = sweep_designs(cfg)
    attrs, grids = read_store(folder / STORE_NAME)
    if list(attrs.get("names", [])) != [str(n) for n in batch.names]:
        raise JaxcathError(
            f"{folder}: config.toml's configurations are not those of {STORE_NAME}; the folder was edited or damaged"
        )
    flat = Solutions.from_grids(grids, slice(0, len(batch.names)))
    mesh = trimesh.load(folder / "aorta.ply", process=False, force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)  # force="mesh" (annotated as any Geometry)
    centerline = np.loadtxt(folder / "aorta_centerline.csv", delimiter=",", skiprows=1, ndmin=2)
    face_data = mesh.metadata.get("_ply_raw", {}).get("face", {}).get("data")
    ends = (
        np.flatnonzero(face_data["vessel_end"])
        if face_data is not None and "vessel_end" in face_data.dtype.names
        else None
    )
    aorta = Aorta(
        np.asarray(mesh.vertices),
        np.asarray(mesh.faces),
        centerline,
        manifest.get("aorta", folder.name),
        source=manifest.get("aorta_source", ""),
        notes=tuple(manifest.get("aorta_notes", ())),
        end_faces=ends,
    )
    counts = manifest.get("lane_status_counts", {})
    by_code = {code: counts.get(status_key(n), 0) for code, n in STATUS_NAMES.items()}
    return result_from_blocks(
        cfg,
        batch,
        aorta,
        flat,
        by_code,
        timings_s=dict(manifest.get("timings_s", {})),
        n_lanes=int(manifest.get("lanes", 0)),
        blocks=int(manifest.get("blocks", 1)),
        resumed_blocks=int(manifest.get("blocks_resumed", 0)),
    )
