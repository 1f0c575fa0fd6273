"""Cohort folders: each patient's run folder plus the cohort table, its summary and its figure.

``outputs/<run-id>/`` is claimed, staged and renamed like a run folder (:mod:`.staging`), so it
appears whole or not at all. A first pass loads every patient's anatomy (:func:`check_patient`,
here or as Dask tasks) before any is solved; each loaded anatomy waits in the cohort's resume
state for its solve, and a patient that cannot be loaded is reported
(:class:`~jaxcath.study.cohort.FailedPatient`) or, with ``cohort.on_error=stop``, ends the cohort.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..study.cohort import CohortTable, FailedPatient, cohort_table, distinct_names, solved
from .cluster import client_for, worker_setup
from .staging import RESUME_DIR
from .store import write_bytes_atomic

__all__ = ["write_cohort", "write_cohort_files", "plot_cohort", "run_patient", "check_patient", "run_cohort_folder"]


def write_cohort(results, root: str | Path = "outputs", run_id: str = "", figures: bool = True, folder=None) -> Path:
    """Write ``root/<run-id>/`` with ``cohort.csv``, ``cohort.json``, ``cohort.png`` and one complete
    run folder per patient; all of it appears at once or not at all.

    ``run_id`` empty means ``cohort-<time>-<random>``; ``folder`` is a
    :class:`~jaxcath.output.staging.RunFolder` claimed before the work (then ``root`` and ``run_id``
    are not used). Returns the folder's path.
    """
    from .staging import claim_run_folder

    folder = folder if folder is not None else claim_run_folder(root, run_id, prefix="cohort-")
    return folder.fill(lambda staging, name: _write_cohort_contents(results, staging, name, figures))


def folder_names(names: list[str]) -> list[str]:
    """Distinct, plain folder names for patients (``run_cohort`` names them so already; a
    library caller's ``Aorta.name`` may hold any characters)."""
    return distinct_names([re.sub(r"[^A-Za-z0-9._+-]+", "-", n).strip("-.")[:100] or "patient" for n in names])


def _best_name(r) -> str | None:
    ranked = np.nonzero(r.scores.ranked)[0]
    return str(r.batch.names[ranked[np.argmin(r.scores.rank[ranked])]]) if len(ranked) else None


def _write_cohort_contents(results, tmp: Path, run_id: str, figures: bool) -> None:
    from .rundir import write_run

    for r, name in zip(solved(results), folder_names([r.aorta.name for r in solved(results)])):
        write_run(r, tmp, name, figures=figures)
    write_cohort_files(results, tmp, run_id, figures)


def write_cohort_files(
    results, tmp: Path, run_id: str, figures: bool, timings: dict | None = None, extra: dict | None = None
) -> None:
    """``cohort.csv``, ``cohort.json``, and with ``figures`` ``cohort.png`` and ``cohort_report.html``, of the
    patients' results into ``tmp``."""
    from .rundir import trust_note

    t = cohort_table(results)
    _write_table(t, solved(results), tmp / "cohort.csv")
    pick = t.pick
    ok = solved(results)
    failed = [r for r in results if isinstance(r, FailedPatient)]
    summary = {
        "run_id": run_id,
        "patients": [
            {
                "name": r.name,
                "source": r.source,
                "problems": 0,
                "centerline_length_mm": None,
                "best": None,
                "left_out": True,
                "error": r.reason,
            }
            if isinstance(r, FailedPatient)
            else {
                "name": r.aorta.name,
                "source": r.aorta.source,
                "problems": int(r.n_problems),
                "centerline_length_mm": round(float(r.aorta.centerline_length_mm), 1),
                "best": _best_name(r),
                "left_out": bool(out),
            }
            for r, out in zip(results, t.left_out)
        ],
        "patients_failed": len(failed),
        "pick": None
        if pick < 0
        else {"name": t.names[pick], "worst_score": float(t.worst[pick]), "mean_score": float(t.mean[pick])},
        "pick_rule": "lowest worst-case eq. (11) score over the patients, ties by the mean",
        "configurations_complete": int(t.complete.sum()),
        "notes": [f"{r.aorta.name}: {note}" for r in ok if (note := trust_note(r))]
        + [
            f"{r.name}: could not be loaded, left out of the mean, the worst case and the pick: {r.reason}"
            for r in failed
        ]
        + [
            f"{r.aorta.name}: {r.aorta.notes[-1]}; left out of the mean, the worst case and the pick"
            for r, out in zip(results, t.left_out)
            if out and not isinstance(r, FailedPatient)
        ]
        + _score_note(ok),
        "timings_s": {
            k: round(float(v), 3)
            for k, v in (
                timings
                if timings is not None
                else {k: sum(float(r.timings_s.get(k, 0.0)) for r in ok) for k in ("aorta", "compile", "fit")}
            ).items()
        },
        **(extra or {}),
    }
    (tmp / "cohort.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        from .report_html import write_cohort_report

        plot_cohort(t, tmp / "cohort.png")
        write_cohort_report(results, t, tmp)  # cohort_report.html, self-contained


def _score_note(results) -> list[str]:
    """The score weights' note (:attr:`~jaxcath.config.ScoreConfig.note`), once, if any."""
    score = getattr(getattr(results[0], "cfg", None), "score", None) if results else None
    return [score.note] if score is not None and score.note else []


def _write_table(t: CohortTable, results, path: Path) -> None:
    pats = t.patients
    cols = (
        ["order", "name", "family", "lengths_mm"]
        + [f"score_{p}" for p in pats]
        + [f"rank_{p}" for p in pats]
        + ["mean_score", "worst_score", "pick"]
    )
    cfgs = results[0].batch.configurations
    with open(path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols)
        for n, i in enumerate(t.order, start=1):
            wr.writerow(
                [n if t.complete[i] else "", t.names[i], cfgs[i].family, cfgs[i].lengths_label]
                + ["" if out else f"{v:.6g}" for v, out in zip(t.score[i], t.left_out)]
                + ["" if out else int(v) for v, out in zip(t.rank[i], t.left_out)]
                + [f"{t.mean[i]:.6g}", f"{t.worst[i]:.6g}", int(i == t.pick)]
            )


#: Up to this many patients, the cohort figure marks each; beyond, a box per configuration.
MARKED_PATIENTS = 10


def plot_cohort(t: CohortTable, path: Path, top: int = 20) -> None:
    """Figure: the ``top`` configurations by worst case; per patient score (a marker each, or
    beyond :data:`MARKED_PATIENTS` patients their distribution as a box), mean and worst."""
    from matplotlib.figure import Figure  # no pyplot: no backend switch

    idx = [i for i in t.order if t.complete[i]][:top]
    P = len(t.patients)
    fig = Figure(figsize=(8.5, 0.32 * len(idx) + 1.6))
    ax = fig.subplots()
    y = np.arange(len(idx))[::-1]
    ax.barh(y, t.worst[idx], color="0.85", label="worst case")
    markers = "osD^v<>ph*"
    used = [p for p in range(P) if not t.left_out[p]]
    if len(used) <= MARKED_PATIENTS:
        for p in used:
            ax.scatter(t.score[idx, p], y, s=18, marker=markers[p % len(markers)], zorder=3, label=t.patients[p])
    elif idx:  # many patients: one marker each would be noise; their distribution per configuration
        ax.boxplot(
            [t.score[i, used] for i in idx],
            positions=y,
            vert=False,
            widths=0.5,
            showfliers=True,
            flierprops={"markersize": 2},
            medianprops={"color": "tab:blue"},
            zorder=3,
        )
        ax.plot([], [], color="tab:blue", label=f"{len(used)} patients: median, quartiles")
    ax.scatter(t.mean[idx], y, marker="|", s=160, color="k", zorder=4, label="mean")
    ax.set_yticks(y, [("* " if i == t.pick else "") + t.names[i] for i in idx], fontsize=8)
    ax.set_xlabel("eq. (11) score (lower is better)")
    ax.set_title(f"cohort of {P}: top {len(idx)} configurations by worst case (* = pick)", fontsize=9)
    finite = t.score[idx][np.isfinite(t.score[idx])]
    if finite.size:
        ax.set_xlim(0.9 * finite.min(), 1.03 * max(finite.max(), np.nanmax(t.worst[idx])))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


class PatientRun(NamedTuple):
    """A patient solved but not yet written (:func:`solve_patient`): its result and the
    partial folder that holds its streamed blocks."""

    name: str
    result: object
    stage: Path
    final: Path


def anatomy_file(resume: Path, name: str) -> Path:
    """Where the first pass keeps patient ``name``'s loaded anatomy until it is solved."""
    return Path(resume) / f"anatomy-{name}.pickle"


def check_patient(cfg, spec: str, name: str, keep: str, worker: bool = False) -> tuple[float, str]:
    """The first pass for one patient: its anatomy loaded (units, repair, centre line) and kept
    in the file ``keep`` for its solve. Returns the seconds it took and ``""``, or the one-line
    reason it could not be loaded (returned, not raised: a Dask task does not retry a bad
    mesh). ``worker``: as :func:`solve_patient`'s."""
    import pickle
    import time

    from ..study.cohort import load_failure, load_patient

    if worker:
        worker_setup(cfg)
    t0 = time.perf_counter()
    try:
        aorta, _ = load_patient(cfg, spec, name, progress=False)
    except Exception as exc:  # noqa: BLE001 - one patient's mesh must not end the others' study
        return time.perf_counter() - t0, load_failure(exc)
    write_bytes_atomic(Path(keep), pickle.dumps(aorta, protocol=pickle.HIGHEST_PROTOCOL))
    return time.perf_counter() - t0, ""


def solve_patient(
    cfg, spec: str, name: str, root: str | Path, worker: bool = False, anatomy: str = "", load_s: float = 0.0
) -> PatientRun | None:
    """Patient ``spec``'s sweep, streamed block by block into ``root/.tmp-<name>``
    (:mod:`.store`, resumable); ``None`` when its folder ``root/<name>`` is complete already.

    ``worker``: this is a fresh process (a Dask worker): set up XLA's flags, the compile cache
    and, for ``fit.dtype=float64``, JAX's 64-bit mode first, as the CLI does. ``anatomy``: the
    file :func:`check_patient` kept the loaded anatomy in (read, and removed once solved; loaded
    again when it is gone, as after a Dask retry), and ``load_s`` the seconds that loading took:
    the patient's ``timings_s["aorta"]``.
    """
    import pickle
    import time

    from ..study.cohort import load_patient, patient_config
    from ..study.sweep import run_sweep
    from .store import open_store

    if worker:
        worker_setup(cfg)
    root = Path(root)
    final = root / name
    if (final / "manifest.json").is_file():
        return None
    stage = root / f".tmp-{name}"
    stage.mkdir(exist_ok=True)
    kept = Path(anatomy) if anatomy else None
    if kept is not None and kept.is_file():
        with open(kept, "rb") as fh:
            aorta = pickle.load(fh)  # written by check_patient into this cohort's own resume state
        pcfg = patient_config(cfg, aorta)
    else:
        t0 = time.perf_counter()
        aorta, pcfg = load_patient(cfg, spec, name)
        load_s = time.perf_counter() - t0
    # a partial folder of another fingerprint restarts: the cohort's own state matched already
    result = run_sweep(pcfg, aorta, store=open_store(stage, pcfg, restart=True), allow_short=True)
    result.timings_s["aorta"] = load_s  # loading, repair and centre line (issue 27: it was 0 for every patient)
    result.timings_s["total"] = result.timings_s.get("total", 0.0) + load_s
    if kept is not None:
        kept.unlink(missing_ok=True)
    return PatientRun(name, result, stage, final)


def finish_patient(run: PatientRun | None, figures: bool = True, command: str = "", patients: int = 1) -> None:
    """Write a solved patient's run folder (:func:`~jaxcath.output.rundir.write_contents`) into
    its partial folder, drop the resume state and rename it into place: complete or absent.
    ``patients``: the cohort's size (``output.trajectories=auto`` counts the cohort's problems)."""
    import os
    import shutil

    from .rundir import write_contents

    if run is None:
        return
    write_contents(run.result, run.stage, run.name, figures, command, patients)
    shutil.rmtree(run.stage / RESUME_DIR, ignore_errors=True)
    os.rename(run.stage, run.final)


def run_patient(
    cfg,
    spec: str,
    name: str,
    root: str | Path,
    figures: bool = True,
    worker: bool = False,
    command: str = "",
    patients: int = 1,
    anatomy: str = "",
    load_s: float = 0.0,
) -> str:
    """Patient ``spec``'s complete run folder ``root/<name>``: :func:`solve_patient` then
    :func:`finish_patient`. A patient whose folder is complete already is left alone, so a task
    run twice (a Dask retry) writes nothing twice. Returns ``name``."""
    finish_patient(solve_patient(cfg, spec, name, root, worker, anatomy, load_s), figures, command, patients)
    return name


def _record(name: str, spec: str, cfg) -> dict:
    """A finished patient's record: its folder name, its spec and the size classes it was
    solved with (resolved for the cohort: :func:`~jaxcath.study.cohort.cohort_config`)."""
    return {"patient": name, "spec": spec, "size_classes": int(cfg.fit.size_classes)}


def _key(record: dict) -> tuple:
    return record.get("spec"), record.get("size_classes")


def _finished(stage: Path, state, name: str, want: tuple) -> bool:
    """Patient ``name``'s folder is complete and was made as ``want`` (spec, size classes) says."""
    record = state.done(f"patient-{name}")
    return record is not None and _key(record) == want and (stage / name / "manifest.json").is_file()


def _drop_other_patients(stage: Path, wanted: dict[str, tuple], state) -> None:
    """Remove what a resumed cohort holds of patients no longer in it, or now made otherwise
    (another spec, or other size classes: a cohort that grew past 1,000 configuration-patient
    pairs): their folders, partial folders and records, so the cohort folder holds exactly its
    patients, all solved alike."""
    import shutil

    for rec in sorted(state.resume.glob("block-patient-*.json")):
        name = rec.stem[len("block-patient-") :]
        done = state.done(f"patient-{name}") or {}
        if wanted.get(name) != _key(done):
            rec.unlink(missing_ok=True)
            shutil.rmtree(stage / name, ignore_errors=True)
    for d in stage.iterdir():
        if d.is_dir() and d.name != RESUME_DIR:
            name = d.name.removeprefix(".tmp-")
            if name not in wanted or (d.name == name and not _finished(stage, state, name, wanted[name])):
                shutil.rmtree(d, ignore_errors=True)


def _check_files(specs: list[str]) -> None:
    """A patient's mesh file that does not exist is one line before any patient is solved."""
    from ..errors import JaxcathError

    for spec in specs:
        if not spec.startswith(("builtin", "synthaorta:")) and not Path(spec).is_file():
            raise JaxcathError(f"--patients: {spec}: no such file; check the path (nothing was computed)")


def _first_pass(cfg, specs, names, todo, resume: Path, log, client=None, token: str = "") -> tuple[dict, dict]:
    """Every patient of ``todo`` loaded before any is solved (:func:`check_patient`, here or as
    Dask tasks on ``client``), under a progress bar of its own; each loaded anatomy is kept in
    ``resume`` (:func:`anatomy_file`) for its solve. Returns index -> loading seconds for the
    patients loaded and index -> reason for the others (``cohort.on_error=skip``); with
    ``cohort.on_error=stop`` the first that cannot be loaded raises its one line."""
    import time

    from ..study.cohort import all_failed, stop_line
    from ..study.sweep import _progress

    t0 = time.perf_counter()
    bar = _progress(
        len(todo), "cohort: loading every patient (units, repair, centre line)", cfg.output.progress, unit="patient"
    )
    loads, failed = {}, {}

    def done(i: int, seconds: float, reason: str) -> None:
        if bar is not None:
            bar.update(1)
        if not reason:
            loads[i] = seconds
            return
        if cfg.cohort.on_error == "stop":
            raise stop_line(cfg, i, len(specs), specs[i], reason)
        failed[i] = reason
        log(f"cohort: patient {i + 1} of {len(specs)} ({names[i]}) cannot be loaded, left out: {reason}")

    try:
        if client is None:
            for i in todo:
                done(i, *check_patient(cfg, specs[i], names[i], str(anatomy_file(resume, names[i]))))
        else:
            from distributed import as_completed

            futs = {
                client.submit(
                    check_patient,
                    cfg,
                    specs[i],
                    names[i],
                    str(anatomy_file(resume, names[i])),
                    True,
                    key=f"jaxcath-load-{i}-{token}",
                    pure=False,
                ): i
                for i in todo
            }
            for fut in as_completed(futs):
                done(futs[fut], *fut.result())
    finally:
        if bar is not None:
            bar.close()
    if len(failed) == len(specs):
        raise all_failed(failed)
    if todo:
        log(
            f"cohort: {len(loads)} of {len(todo)} patients loaded in {time.perf_counter() - t0:.1f} s"
            + (f"; {len(failed)} cannot be (left out, exit status 3)" if failed else "")
        )
    return loads, failed


def _serial_patients(
    cfg, specs, names, todo, stage: Path, state, log, command: str, keep: dict | None = None, loads: dict | None = None
) -> None:
    """The patients one after the other in this process, each written (figures, VTK files,
    report) in a background thread while the next one is solved: the writing is mostly
    single-threaded Python, the fit and eq. (10) keep the cores busy meanwhile. At most one
    patient waits to be written, so memory stays bounded. A writer's error is raised here once
    the next patient is solved (or, when that solve fails first, that error is; the writer
    still finishes and records its patient)."""
    from concurrent.futures import ThreadPoolExecutor

    def finish(run, i):
        finish_patient(run, cfg.output.figures, command, len(specs))
        state.mark(f"patient-{names[i]}", _record(names[i], specs[i], cfg))

    pending = None
    with ThreadPoolExecutor(1, thread_name_prefix="jaxcath-write") as pool:
        for i in todo:
            log(f"cohort: patient {i + 1} of {len(specs)}: {names[i]}")
            run = solve_patient(
                cfg, specs[i], names[i], stage, anatomy=(keep or {}).get(i, ""), load_s=(loads or {}).get(i, 0.0)
            )
            if pending is not None:
                pending.result()
            pending = pool.submit(finish, run, i)
        if pending is not None:
            pending.result()


def run_cohort_folder(cfg, specs: list[str], folder, cluster: str = "", log=print, command: str = "") -> list:
    """A cohort streamed into a claimed folder (:class:`~jaxcath.output.staging.RunFolder`):
    each patient's run folder (:func:`run_patient`) serially or as Dask tasks (``cluster``),
    each recorded in the cohort's resume state as it finishes, then the cohort's own files from
    the patients' folders as written (:func:`~jaxcath.output.load.load_run`), so a serial, a
    distributed and a resumed cohort write the same ``cohort.csv``. Every patient is loaded
    first (:func:`_first_pass`); one that cannot be is a
    :class:`~jaxcath.study.cohort.FailedPatient` in the results (``cohort.on_error=skip``) or
    ends the cohort before anything is solved (``stop``). Returns the patients' results; the
    caller commits the folder."""
    import hashlib
    import time

    from ..config import to_toml
    from ..study.cohort import check_cohort_config, check_left_out, cohort_config, patient_names
    from .load import load_run
    from .store import RunState

    check_cohort_config(cfg, len(specs))
    _check_files(specs)
    names = patient_names(specs)
    stage = Path(folder.staging)
    clean = type(cfg.output)()
    import dataclasses

    # the cohort table (what to do with a patient that cannot be loaded) decides no result
    fp = hashlib.sha256(to_toml(dataclasses.replace(cfg, output=clean, cohort=type(cfg.cohort)())).encode()).hexdigest()
    # resolved after the fingerprint and recorded per patient: a rerun with patients added or
    # removed keeps those it has, unless the resolved size classes changed (they are redone)
    cfg = cohort_config(cfg, len(specs))
    # the configuration decides the results; each finished patient is recorded by its folder
    # name, spec and size classes
    state = RunState(stage, {"fingerprint": fp}, what="configuration")
    state.start()
    wanted = {n: _key(_record(n, sp, cfg)) for n, sp in zip(names, specs)}
    _drop_other_patients(stage, wanted, state)
    todo = [i for i in range(len(specs)) if not _finished(stage, state, names[i], wanted[names[i]])]
    resumed = len(specs) - len(todo)
    if resumed:
        log(f"cohort: {resumed} of {len(specs)} patients finished before, resumed")
    t0 = time.perf_counter()
    client = local = None
    if cluster and todo:
        client, local = client_for(cluster)
    try:
        where = stage.resolve()  # a worker elsewhere resolves a relative path against its own directory
        token = hashlib.sha256(f"{fp}\0{where}".encode()).hexdigest()[:16]  # this cohort's tasks only
        if client is not None:
            log(
                f"cohort: {len(todo)} patients as tasks on {cluster} ({len(client.scheduler_info()['workers'])} "
                "workers)"
            )
        resume = where / RESUME_DIR
        resume.mkdir(exist_ok=True)
        loads, failed = _first_pass(cfg, specs, names, todo, resume, log, client, token)
        run = [i for i in todo if i not in failed]
        keep = {i: str(anatomy_file(resume, names[i])) for i in run}
        if client is not None and run:
            from distributed import as_completed

            futs = {
                client.submit(
                    run_patient,
                    cfg,
                    specs[i],
                    names[i],
                    str(where),
                    cfg.output.figures,
                    True,
                    command,
                    len(specs),
                    keep[i],
                    loads[i],
                    key=f"jaxcath-patient-{i}-{token}",
                    retries=2,
                    pure=False,
                ): i
                for i in run
            }
            for fut in as_completed(futs):
                fut.result()  # a task's error is raised here, as in the serial run
                i = futs[fut]
                state.mark(f"patient-{names[i]}", _record(names[i], specs[i], cfg))
        else:
            _serial_patients(cfg, specs, names, run, stage, state, log, command, keep, loads)
    finally:
        if client is not None:
            client.close()
            if local is not None:
                local.close()
    results = [
        FailedPatient(n, sp, failed[i]) if i in failed else load_run(stage / n)
        for i, (n, sp) in enumerate(zip(names, specs))
    ]
    check_left_out(results, log)
    timings = {k: sum(float(r.timings_s.get(k, 0.0)) for r in solved(results)) for k in ("aorta", "compile", "fit")}
    timings["patients_wall"] = time.perf_counter() - t0
    write_cohort_files(
        results,
        stage,
        folder.run_id,
        cfg.output.figures,
        timings,
        extra={"cluster": cluster or "serial", "patients_resumed": resumed},
    )
    return results
