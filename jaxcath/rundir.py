"""Run folders: written whole into a hidden temporary folder, then renamed into place.

A run folder is complete or absent: if anything fails while writing, the temporary folder is
removed and nothing appears under ``outputs/``. See ``outputs/README.md`` for the contract.
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import json
import platform
import shutil
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from .aorta import arc_length
from .config import to_toml
from .design import Configuration
from .errors import JaxcathError
from .kinematics import paper_eta, w_to_radius_eta

SCORE_COLUMNS = ["rank", "name", "family", "lengths_mm", "catheter_length_mm", "positions", "d_p",
                 "theta_rad", "score"]


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("jaxcath", "jax", "jaxlib", "numpy", "scipy", "trimesh", "open3d", "matplotlib", "optax"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def trajectory_arrays(result) -> dict[str, np.ndarray]:
    """The ``trajectories.npz`` arrays (C, J, ...) of a :class:`~jaxcath.sweep.SweepResult`."""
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
        "objective_solver": grid(result.objective_solver, np.nan, np.float64),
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


def _score_rows(result) -> list[dict]:
    b, s = result.batch, result.scores
    rows = []
    for i in np.argsort(s["rank"]):
        cfg: Configuration = b.configurations[i]
        rows.append({"rank": int(s["rank"][i]), "name": cfg.name, "family": cfg.family,
                     "lengths_mm": cfg.lengths_label, "catheter_length_mm": f"{cfg.length_mm:g}",
                     "positions": int(s["positions"][i]), "d_p": f"{s['d_p'][i]:.6g}",
                     "theta_rad": f"{s['theta'][i]:.6g}", "score": f"{s['score'][i]:.6g}"})
    return rows


def new_run_id() -> str:
    return _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def write_run(result, root: str | Path, run_id: str = "", figures: bool = True) -> Path:
    """Write a complete run folder ``root/<run-id>`` and return its path."""
    import trimesh

    root = Path(root)
    run_id = run_id or new_run_id()
    final = root / run_id
    if final.exists():
        if run_id == result.cfg.output.run_id:
            raise JaxcathError(f"output.run_id: '{final}' already exists; choose another run id")
        run_id = f"{run_id}-{int(time.time() * 1000) % 100000:05d}"
        final = root / run_id
    with atomic_folder(root, run_id) as tmp:
        t0 = time.perf_counter()
        rows = _score_rows(result)
        with open(tmp / "scores.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, SCORE_COLUMNS)
            wr.writeheader()
            wr.writerows(rows)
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
        status_names = ["converged", "iteration_limit", "non_finite", "infeasible"]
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
            "status_counts": {n: int(np.sum(result.status == k)) for k, n in enumerate(status_names)},
            "lane_status_counts": {n: int(np.sum(result.lane_status == k)) for k, n in enumerate(status_names)},
            "timings_s": {k: round(float(v), 4) for k, v in timings.items()},
            "versions": _versions(),
            "platform": {"machine": platform.machine(), "system": platform.system(),
                         "jax_backend": _backend()},
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return final


@contextlib.contextmanager
def atomic_folder(root: Path, name: str):
    """Yield a hidden staging folder ``root/.tmp-<name>``; rename it to ``root/<name>`` when the
    block succeeds, remove it when anything fails (even Ctrl-C): complete or absent."""
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise JaxcathError(f"output.root: cannot create '{root}': {exc.strerror}") from None
    tmp = root / f".tmp-{name}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        tmp.rename(root / name)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _backend() -> str:
    import jax

    return jax.default_backend()
