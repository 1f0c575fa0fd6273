"""Run folders: what a sweep writes, into a claimed staging folder renamed into place.

A run folder is complete or absent (:mod:`jaxcath.output.staging`): if anything fails while writing,
the staging folder is removed and nothing appears under ``outputs/``. ``manifest.json`` holds
the SHA-256 of every other file, so a reader (``jaxcath export``, ``load_run``) can tell an
edited or damaged file (:func:`verify_files`). A full disk (or a lost permission) while writing
is one line, and a failed :func:`write_contents` removes what it wrote, so a staging folder kept
for resuming holds no half-written file. See ``outputs/README.md`` for the contract.
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import json
import os
import platform
import shutil
import subprocess
import time
import zipfile
from pathlib import Path

import jax
import numpy as np

from ..anatomy.synthaorta import parse_spec
from ..catheter.design import Configuration
from ..config import AortaConfig, FitConfig, to_toml
from ..errors import JaxcathError
from ..fit.runner import default_workers
from ..fit.solution import GRID_FIELDS, STATUS_NAMES, grid_slots
from ..report import html
from ..report.notes import trust_note, versions
from ..report.vtk_files import write_vtk_files
from ..runtime import timed
from ..study.blocks import BlockRecord, block_ranges, positions_padded
from ..study.estimate import estimate_run_folder, keeps_points
from .staging import RunFolder, claim_run_folder, write_error
from .store import STORE_NAME, ResultStore, sha256_file, sweep_fingerprint, tree_hash

SCORE_COLUMNS = [
    "rank",
    "name",
    "family",
    "lengths_mm",
    "catheter_length_mm",
    "positions",
    "d_p",
    "theta_rad",
    "score",
    "problems_failed",
    "note",
]


def trajectory_arrays(result, points: bool = True) -> dict[str, np.ndarray]:
    """The ``trajectories.npz`` arrays (C, J, ...) of a :class:`~jaxcath.study.sweep.SweepResult`
    (``points``: with every catheter's centre line, recomputed; memory grows with the sweep)."""
    batch = result.batch
    C = batch.actuator_length.shape[0]
    J = positions_padded(result.c, C)
    sol = result.solutions.stored()  # a result computed in memory holds the solver's dtypes
    out = {"names": batch.names.astype(str), **sol.to_grids(batch, result.aorta.centerline, slice(0, C), J)}
    if points:
        grid = np.full((C, J, batch.sample_part.shape[1], 3), np.nan)
        grid[result.c, grid_slots(result.c, C)] = result.catheter_points()
        out["points"] = grid
    return out


def write_result_store(result, folder: Path) -> None:
    """``results.zarr`` of a result computed in memory (a library call of ``run_sweep`` without
    a store), block by block as a streamed sweep writes it."""
    arrays = trajectory_arrays(result, points=False)
    bc, (C, K) = result.cfg.output.block_configs, result.batch.actuator_length.shape
    store = ResultStore(
        folder,
        sweep_fingerprint(result.cfg, result.aorta),
        list(result.batch.names),
        arrays["valid"].shape[1],
        K,
        bc,
        attrs={"aorta": result.aorta.name},
    )
    for k, rows in enumerate(block_ranges(C, bc)):
        store.write_block(k, {n: arrays[n][rows] for n in GRID_FIELDS}, BlockRecord())
    store.finish()


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``numpy.savez_compressed`` with fixed member dates: the same arrays give the same bytes
    (numpy stamps each member with the current time), so runs can be compared file by file."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, a in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            # level 1: float arrays compress little better at numpy's default 6, at 3x the time
            # (set on the member: ZipFile's own compresslevel covers only write()/writestr())
            info._compresslevel = 1  # pyright: ignore[reportAttributeAccessIssue]  (private; public from 3.13)
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)


def keeps_trajectories(result, patients: int = 1) -> bool:
    """Whether the run folder gets ``trajectories.npz`` (``output.trajectories``). In a cohort
    of ``patients``, ``auto`` counts the cohort's problems (patients x this one's), so a large
    cohort's folders hold solutions, not every catheter point, wherever they were computed."""
    return keeps_points(result.cfg.output.trajectories, result.n_problems * max(1, patients))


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
        rows.append(
            {
                "rank": int(s.rank[i]) if s.ranked[i] else "",
                "name": cfg.name,
                "family": cfg.family,
                "lengths_mm": cfg.lengths_label,
                "catheter_length_mm": f"{cfg.length_mm:g}",
                "positions": n_pos,
                "d_p": f"{s.d_p[i]:.6g}",
                "theta_rad": f"{s.theta[i]:.6g}",
                "score": f"{s.score[i]:.6g}",
                "problems_failed": n_bad,
                "note": note,
            }
        )
    return rows


def write_run(
    result,
    root: str | Path = "outputs",
    run_id: str = "",
    figures: bool = True,
    folder: RunFolder | None = None,
    command: str = "",
) -> Path:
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
    try:
        return folder.fill(lambda staging, name: write_contents(result, staging, name, figures, command))
    except OSError as exc:  # a full disk, a lost permission: one line (the folder is discarded or kept)
        err = write_error(exc, folder.staging, estimate_run_folder(result.cfg, result.aorta))
        if err is None:
            raise
        raise err from None


def _removed_on_failure(write):
    """Decorator of :func:`write_contents`: if it fails (a full disk, an interruption), every file
    of the run folder in ``tmp`` is removed again (not the hidden staging state, nor a
    ``results.zarr`` that was there before: a streamed sweep's finished blocks), so a staging
    folder kept for resuming holds no half-written file."""

    @functools.wraps(write)
    def wrapped(result, tmp: Path, *args, **kwargs):
        keep = STORE_NAME if (Path(tmp) / STORE_NAME).exists() else None
        try:
            return write(result, tmp, *args, **kwargs)
        except BaseException:
            for p in Path(tmp).iterdir():
                if p.name.startswith(".") or p.name == keep:
                    continue
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
            raise

    return wrapped


@_removed_on_failure
def write_contents(result, tmp: Path, run_id: str, figures: bool, command: str = "", patients: int = 1) -> None:
    """Everything of a run folder into ``tmp`` (not committed: :func:`write_run` does that);
    ``patients``: the size of the cohort this folder is one patient of (:func:`keeps_trajectories`)."""
    import trimesh  # heavy: imported when the folder is written (import jaxcath does not load it)

    t0 = time.perf_counter()
    timings = dict(result.timings_s)
    with timed(timings, "write"):
        write_scores(result, tmp / "scores.csv")
        if not (tmp / STORE_NAME).is_dir():  # a streamed sweep wrote it already, block by block
            write_result_store(result, tmp)
        if keeps_trajectories(result, patients):
            save_npz(tmp / "trajectories.npz", trajectory_arrays(result))
        cl = result.aorta.centerline
        np.savetxt(tmp / "aorta_centerline.csv", cl, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
        surface = trimesh.Trimesh(result.aorta.vertices, result.aorta.faces, process=False)
        if result.aorta.end_faces is not None:  # which faces close the vessel's ends (not wall), for load_run
            ends = np.isin(np.arange(len(surface.faces)), result.aorta.end_faces)
            surface.face_attributes["vessel_end"] = ends.astype(np.uint8)
        surface.export(tmp / "aorta.ply")
        with timed(timings, "vtk"):
            write_vtk_files(result, tmp)  # aorta.vtp, centerline.vtp, catheters/ (ParaView, 3D Slicer)
        (tmp / "config.toml").write_text(to_toml(result.cfg))
    if figures:
        # matplotlib (about 1 s to import) loads only when a folder's PNGs are drawn
        from ..report import run_figures

        with timed(timings, "figures"):
            run_figures.make_figures(result, tmp, top=result.cfg.output.top)
        with timed(timings, "report"):
            stages = {**{k: v for k, v in timings.items() if k != "total"}, "sweep": result.timings_s["total"]}
            html.write_report(result, tmp, timings=stages)  # report.html: one self-contained page, offline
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
        "blocks": int(result.blocks),
        "blocks_resumed": int(result.resumed_blocks),
        "blocks_recomputed": [int(k) for k in result.recomputed_blocks],
        "status_counts": {status_key(n): int(np.sum(result.status == k)) for k, n in STATUS_NAMES.items()},
        "lane_status_counts": {status_key(n): int(np.sum(result.lane_status == k)) for k, n in STATUS_NAMES.items()},
        # why they ended so: problems with an actuator on its curvature bound, with eq. (6) active
        "status_causes": {
            name: {status_key(n): int(np.sum(mask & (result.status == k))) for k, n in STATUS_NAMES.items()}
            for name, mask in result.status_causes()._asdict().items()
        },
        "configurations_unranked": int(np.sum(s.problems_failed > 0)),
        # catheter vertices past a vessel end (a cap, a cut face): outside the modelled vessel,
        # not penetration (left out of eq. 10)
        "past_end": {"problems": int(np.sum(result.n_past_end > 0)), "vertices": int(np.sum(result.n_past_end))},
        "trust": trust_note(result),
        "score": result.cfg.score.record(),  # eq. (11)'s weights; a note when they do not sum to 1
        "timings_s": {k: round(float(v), 4) for k, v in timings.items()},
        "versions": versions(),
        "platform": platform_info(result.cfg.fit),
        "provenance": provenance(result.aorta.source, result.cfg.aorta, command),
        "files": file_hashes(tmp),
    }
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")


def status_key(status_name: str) -> str:  # "iteration limit" -> "iteration_limit"
    return status_name.replace(" ", "_").replace("-", "_")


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
    and of each ``.zarr`` store (:func:`~jaxcath.output.store.tree_hash`), by name: a manifest's
    ``files``."""
    out = {}
    for f in sorted(folder.iterdir()):
        if f.name.startswith("."):
            continue
        if f.is_file():
            out[f.name] = sha256_file(f)
        elif f.name.endswith(".zarr") and f.is_dir():  # a chunked store: one hash over its files
            out[f.name] = tree_hash(f)
    return out


#: The files a reader of a run folder checks against ``manifest.json`` (those the folder has).
VERIFIED_FILES = ("config.toml", STORE_NAME, "trajectories.npz", "scores.csv", "aorta_centerline.csv")


def verify_files(folder: Path, manifest, action: str, names=VERIFIED_FILES) -> None:
    """Check that each of ``names`` in ``folder`` (those present) has the SHA-256 (a store: its
    :func:`~jaxcath.output.store.tree_hash`, over every chunk) that ``manifest`` (the folder's
    parsed ``manifest.json``) records; raise a one-line :class:`JaxcathError` naming the first
    that does not, ending in ``action`` (what to do). Each file is hashed once."""
    folder = Path(folder)
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict):
        raise JaxcathError(
            f"{folder / 'manifest.json'} records no file checksums (a run folder from an older "
            f"jaxcath, or an edited manifest); {action}"
        )
    for name in names:
        path = folder / name
        if not path.exists():
            continue
        if files.get(name) != (tree_hash(path) if path.is_dir() else sha256_file(path)):
            raise JaxcathError(
                f"{path} does not match the checksum in manifest.json (edited or damaged since the run); {action}"
            )


def fmt_number(x) -> str:
    """A float as a CSV cell: 6 significant digits, ``nan`` for a non-finite value."""
    return f"{float(x):.6g}" if np.isfinite(x) else "nan"


def input_files(source: str, aorta: AortaConfig | None = None) -> list[Path]:
    """The files an anatomy was read from: a mesh file (and ``aorta.centerline``'s file), or a
    SynthAorta case's node, skeleton and connectivity files; none for the built-in aorta."""
    files: list[Path] = []
    if source.startswith("synthaorta:"):
        try:
            folder, n = parse_spec(source)
        except Exception:  # a spec the loader took has parsed before; never fail a finished run on this
            return files
        files += [
            folder / "MeshNodes" / f"MeshNodes_{n}.bin",
            folder / "SkeletonData" / f"SkeletonNodes_{n}.bin",
            folder / "SkeletonData" / f"SkeletonRadii_{n}.bin",
        ]
        files += sorted((folder / "ConnectivityMatrices").glob("*.bin"))
    elif source and not source.startswith("builtin") and Path(source).is_file():
        files.append(Path(source))
    if aorta is not None and aorta.centerline and Path(aorta.centerline).is_file():
        files.append(Path(aorta.centerline))
    return [f for f in files if f.is_file()]


def provenance(source: str, aorta: AortaConfig | None = None, command: str = "") -> dict:
    """Where a run came from: the SHA-256 of its input files (by absolute path), the exact
    command line (the CLI passes it; empty for a library call) and the git commit of the
    jaxcath source when it is a git checkout (with ``dirty`` when it has uncommitted changes)."""
    return {
        "inputs": {str(f.resolve()): sha256_file(f) for f in input_files(source, aorta)},
        "command": command,
        "git": _git_commit(),
    }


def _git_commit() -> dict:
    src = Path(__file__).resolve().parents[2]
    if not (src / ".git").exists():
        return {}
    try:
        head = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": head, "dirty": bool(dirty)} if head else {}


def platform_info(fit: FitConfig) -> dict:
    """The machine, the JAX backend and devices, the solver threads and the XLA flags."""
    return {
        "machine": platform.machine(),
        "system": platform.system(),
        "jax_backend": _backend(),
        "devices": _device_count(),
        "solver_workers": int(fit.workers or default_workers()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def _device_count() -> int:
    return len(jax.local_devices())


def _backend() -> str:
    return jax.default_backend()
