"""Run folders: what a sweep writes, into a claimed staging folder renamed into place.

A run folder is complete or absent (:mod:`jaxcath.output.staging`): if anything fails while writing,
the staging folder is removed and nothing appears under ``outputs/``. ``manifest.json`` holds
the SHA-256 of every other file, so a reader (``jaxcath export``) can tell an edited or
damaged file. See ``outputs/README.md`` for the contract.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import json
import os
import platform
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from ..catheter.design import Configuration
from ..catheter.kinematics import paper_eta, w_to_radius_eta
from ..config import to_toml
from ..fit.runner import default_workers
from ..fit.solution import STATUS_NAMES
from ..polyline import arc_length
from .staging import RunFolder, claim_run_folder

SCORE_COLUMNS = ["rank", "name", "family", "lengths_mm", "catheter_length_mm", "positions", "d_p",
                 "theta_rad", "score", "problems_failed", "note"]


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("jaxcath", "jax", "jaxlib", "numpy", "scipy", "trimesh", "open3d", "matplotlib", "optax"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def trajectory_arrays(result) -> dict[str, np.ndarray]:
    """The ``trajectories.npz`` arrays (C, J, ...) of a :class:`~jaxcath.study.sweep.SweepResult`."""
    batch = result.batch
    C, K = batch.actuator_length.shape
    counts = np.bincount(result.c, minlength=C)
    J = max(1, counts.max())
    P = batch.sample_part.shape[1]
    slot = np.concatenate([np.arange(n) for n in counts]) if len(result.c) else np.zeros(0, int)
    c = result.c

    def grid(values, fill, dtype=None):
        values = np.asarray(values)
        out = np.full((C, J) + values.shape[1:], fill, dtype or values.dtype)
        out[c, slot] = values
        return out

    radius, _ = w_to_radius_eta(result.w)
    radius = np.where(batch.actuator_mask[c], radius, np.nan)
    eta = paper_eta(result.w, batch.actuator_mask[c])
    position_mm = arc_length(result.aorta.centerline)
    return {
        "names": batch.names.astype(str),
        "position_index": grid(result.j, -1, np.int64),
        "position_mm": grid(position_mm[result.j], np.nan, np.float64),
        "valid": grid(np.ones(len(c), bool), False, bool),
        "objective": grid(result.objective, np.nan, np.float64),
        "objective_solver": grid(result.solver_objective, np.nan, np.float64),
        "penetration": grid(result.penetration, np.nan, np.float64),
        "n_outside": grid(result.n_outside, 0, np.int64),
        "quaternion": grid(result.q, np.nan, np.float64),
        "radius": grid(radius, np.nan, np.float64),
        "eta": grid(eta, np.nan, np.float64),
        "bending_vector": grid(result.w, np.nan, np.float64),
        "points": grid(result.points.reshape(len(c), P, 3), np.nan, np.float64),
        "status": grid(result.status, -1, np.int64),
        "start_kind": grid(result.start_kind, -1, np.int64),
        "constraint": grid(result.constraint, np.nan, np.float64),
    }


def score_rows(result) -> list[dict]:
    b, s = result.batch, result.scores
    rows = []
    for i in s.order:
        cfg: Configuration = b.configurations[i]
        n_pos, n_bad = int(s.positions[i]), int(s.problems_failed[i])
        if n_bad:
            note = f"not ranked: {n_bad} of {n_pos} fits non-finite or infeasible"
        elif n_pos == 0:
            note = "not ranked: longer than the aorta (no positions)"
        else:
            note = ""
        rows.append({"rank": int(s.rank[i]) if s.ranked[i] else "", "name": cfg.name, "family": cfg.family,
                     "lengths_mm": cfg.lengths_label, "catheter_length_mm": f"{cfg.length_mm:g}",
                     "positions": n_pos, "d_p": f"{s.d_p[i]:.6g}", "theta_rad": f"{s.theta[i]:.6g}",
                     "score": f"{s.score[i]:.6g}", "problems_failed": n_bad, "note": note})
    return rows


def write_run(result, root: str | Path = "outputs", run_id: str = "", figures: bool = True,
              folder: RunFolder | None = None) -> Path:
    """Write a complete run folder and return its path.

    Parameters
    ----------
    result : SweepResult
    root : str or Path
        Where run folders go; ignored when ``folder`` is given.
    run_id : str
        Explicit id (an existing folder, or one another run is writing, is refused with one line)
        or empty for a generated id unique to this process.
    figures : bool
        Also write the PNG figures.
    folder : RunFolder, optional
        A folder claimed before the work started (:func:`~jaxcath.output.staging.claim_run_folder`),
        as the CLI does, so a clash is found before computing. It is committed here.
    """
    folder = folder if folder is not None else claim_run_folder(root, run_id)
    return folder.fill(lambda staging, name: _write_contents(result, staging, name, figures))


def _write_contents(result, tmp: Path, run_id: str, figures: bool) -> None:
    import trimesh

    t0 = time.perf_counter()
    write_scores(result, tmp / "scores.csv")
    arrays = trajectory_arrays(result)
    np.savez_compressed(tmp / "trajectories.npz", **arrays)
    np.savetxt(tmp / "aorta_centerline.csv", result.aorta.centerline, delimiter=",", header="x,y,z",
               comments="", fmt="%.6f")
    trimesh.Trimesh(result.aorta.vertices, result.aorta.faces, process=False).export(tmp / "aorta.ply")
    (tmp / "config.toml").write_text(to_toml(result.cfg))
    timings = dict(result.timings_s)
    timings["write"] = time.perf_counter() - t0
    if figures:
        t1 = time.perf_counter()
        from .report import make_figures

        make_figures(result, arrays, tmp, top=result.cfg.output.top)
        timings["figures"] = time.perf_counter() - t1
    timings["sweep"] = result.timings_s["total"]
    timings["total"] = result.timings_s["total"] + (time.perf_counter() - t0)
    s = result.scores
    manifest = {
        "run_id": run_id,
        "created": _dt.datetime.now().isoformat(timespec="seconds"),
        "aorta": result.aorta.name,
        "aorta_source": result.aorta.source,
        "aorta_notes": list(result.aorta.notes),
        "centerline_length_mm": round(float(result.aorta.centerline_length_mm), 3),
        "configurations": int(result.batch.n_configs),
        "problems": int(result.n_problems),
        "lanes": int(result.n_lanes),
        "status_counts": {_key(n): int(np.sum(result.status == k)) for k, n in STATUS_NAMES.items()},
        "lane_status_counts": {_key(n): int(np.sum(result.lane_status == k)) for k, n in STATUS_NAMES.items()},
        "configurations_unranked": int(np.sum(s.problems_failed > 0)),
        "trust": trust_note(result),
        "timings_s": {k: round(float(v), 4) for k, v in timings.items()},
        "versions": versions(),
        "platform": platform_info(result.cfg),
        "files": file_hashes(tmp),
    }
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")


def _key(status_name: str) -> str:  # "iteration limit" -> "iteration_limit"
    return status_name.replace(" ", "_").replace("-", "_")


def trust_note(result) -> str:
    """One line on whether the ranking can be trusted (empty when it can): configurations with
    non-finite or infeasible fits are not ranked (see :func:`~jaxcath.study.score.score_configurations`)."""
    s = result.scores
    bad = np.nonzero(s.problems_failed > 0)[0]
    if len(bad) == 0:
        return ""
    names = ", ".join(str(result.batch.names[i]) for i in bad[:3]) + (", ..." if len(bad) > 3 else "")
    return (f"{len(bad)} of {result.batch.n_configs} configurations ({names}) have non-finite or infeasible "
            f"fits ({int(s.problems_failed.sum())} problems) and are not ranked")


def write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    """A CSV file with a header of ``columns`` and one line per row dict."""
    with open(path, "w", newline="") as fh:
        wr = csv.DictWriter(fh, columns)
        wr.writeheader()
        wr.writerows(rows)


def write_scores(result, path: Path) -> None:
    """``scores.csv`` of a :class:`~jaxcath.study.sweep.SweepResult` (:data:`SCORE_COLUMNS`)."""
    write_csv(path, SCORE_COLUMNS, score_rows(result))


def file_hashes(folder: Path) -> dict[str, str]:
    """The SHA-256 of every file in ``folder`` (not the hidden ones: the staging lock and owner),
    by name: a manifest's ``files``."""
    return {f.name: sha256_file(f) for f in sorted(folder.iterdir()) if f.is_file() and not f.name.startswith(".")}


def fmt_number(x) -> str:
    """A float as a CSV cell: 6 significant digits, ``nan`` for a non-finite value."""
    return f"{float(x):.6g}" if np.isfinite(x) else "nan"


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def platform_info(cfg) -> dict:
    """The machine, the JAX backend and devices, the solver threads and the XLA flags."""
    return {"machine": platform.machine(), "system": platform.system(), "jax_backend": _backend(),
            "devices": _device_count(), "solver_workers": int(cfg.fit.workers or default_workers()),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def _device_count() -> int:
    import jax

    return len(jax.local_devices())


def _backend() -> str:
    import jax

    return jax.default_backend()
