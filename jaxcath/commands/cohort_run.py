"""A cohort streamed into its folder: each patient's run folder, serially or as tasks on an
:class:`~jaxcath.execute.Executor` (a Dask cluster), then the cohort's own files
(:mod:`.cohort_folder`).

``outputs/<run-id>/`` is claimed, staged and renamed like a run folder
(:mod:`jaxcath.output.staging`), so it appears whole or not at all. A first pass loads every
patient's anatomy (:func:`check_patient`, here or as tasks) before any is solved; each loaded
anatomy waits in the cohort's resume state for its solve, and a patient that cannot be loaded is reported
(:class:`~jaxcath.study.cohort.FailedPatient`) or, with ``cohort.on_error=stop``, ends the cohort.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pickle
import shutil
import time
from pathlib import Path
from typing import NamedTuple

from ..config import FitConfig, to_toml
from ..errors import JaxcathError
from ..execute import Executor, SerialExecutor, ThreadExecutor
from ..output.load import load_run
from ..output.rundir import write_contents
from ..output.staging import RESUME_DIR
from ..output.store import RunState, open_store, write_bytes_atomic
from ..study import sweep  # run_sweep and progress_bar through the module: tests replace run_sweep
from ..study.cohort import (
    FailedPatient,
    all_failed,
    check_cohort_config,
    check_left_out,
    cohort_config,
    load_failure,
    load_patient,
    patient_config,
    patient_names,
    solved,
    stop_line,
)
from .cohort_folder import write_cohort_files

__all__ = ["run_patient", "check_patient", "solve_patient", "finish_patient", "run_cohort_folder"]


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


def check_patient(cfg, spec: str, name: str, keep: str) -> tuple[float, str]:
    """The first pass for one patient: its anatomy loaded (units, repair, centre line) and kept
    in the file ``keep`` for its solve. Returns the seconds it took and ``""``, or the one-line
    reason it could not be loaded (returned, not raised: a Dask task does not retry a bad
    mesh)."""
    t0 = time.perf_counter()
    try:
        aorta, _ = load_patient(cfg, spec, name, progress=False)
    except Exception as exc:  # noqa: BLE001 - one patient's mesh must not end the others' study
        return time.perf_counter() - t0, load_failure(exc)
    write_bytes_atomic(Path(keep), pickle.dumps(aorta, protocol=pickle.HIGHEST_PROTOCOL))
    return time.perf_counter() - t0, ""


def solve_patient(
    cfg, spec: str, name: str, root: str | Path, anatomy: str = "", load_s: float = 0.0
) -> PatientRun | None:
    """Patient ``spec``'s sweep, streamed block by block into ``root/.tmp-<name>``
    (:mod:`jaxcath.output.store`, resumable); ``None`` when its folder ``root/<name>`` is complete already.

    ``anatomy``: the
    file :func:`check_patient` kept the loaded anatomy in (read, and removed once solved; loaded
    again when it is gone, as after a Dask retry), and ``load_s`` the seconds that loading took:
    the patient's ``timings_s["aorta"]``.
    """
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
    result = sweep.run_sweep(pcfg, aorta, store=open_store(stage, pcfg, restart=True), allow_short=True)
    result = result.with_load_time(load_s)  # loading, repair and centre line (issue 27: it was 0 for every patient)
    if kept is not None:
        kept.unlink(missing_ok=True)
    return PatientRun(name, result, stage, final)


def finish_patient(run: PatientRun | None, figures: bool = True, command: str = "", patients: int = 1) -> None:
    """Write a solved patient's run folder (:func:`~jaxcath.output.rundir.write_contents`) into
    its partial folder, drop the resume state and rename it into place: complete or absent.
    ``patients``: the cohort's size (``output.trajectories=auto`` counts the cohort's problems)."""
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
    command: str = "",
    patients: int = 1,
    anatomy: str = "",
    load_s: float = 0.0,
) -> str:
    """Patient ``spec``'s complete run folder ``root/<name>``: :func:`solve_patient` then
    :func:`finish_patient`. A patient whose folder is complete already is left alone, so a task
    run twice (a Dask retry) writes nothing twice. Returns ``name``."""
    finish_patient(solve_patient(cfg, spec, name, root, anatomy, load_s), figures, command, patients)
    return name


def _record(name: str, spec: str, fit: FitConfig) -> dict:
    """A finished patient's record: its folder name, its spec and the size classes it was
    solved with (resolved for the cohort: :func:`~jaxcath.study.cohort.cohort_config`)."""
    return {"patient": name, "spec": spec, "size_classes": int(fit.size_classes)}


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
    for spec in specs:
        if not spec.startswith(("builtin", "synthaorta:")) and not Path(spec).is_file():
            raise JaxcathError(f"--patients: {spec}: no such file; check the path (nothing was computed)")


def _first_pass(cfg, specs, names, todo, resume: Path, log, executor: Executor, token: str = "") -> tuple[dict, dict]:
    """Every patient of ``todo`` loaded before any is solved (:func:`check_patient`, here or as
    tasks on ``executor``), under a progress bar of its own; each loaded anatomy is kept in
    ``resume`` (:func:`anatomy_file`) for its solve. Returns index -> loading seconds for the
    patients loaded and index -> reason for the others (``cohort.on_error=skip``); with
    ``cohort.on_error=stop`` the first that cannot be loaded raises its one line."""
    t0 = time.perf_counter()
    bar = sweep.progress_bar(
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
            raise stop_line(cfg.cohort, i, len(specs), specs[i], reason)
        failed[i] = reason
        log(f"cohort: patient {i + 1} of {len(specs)} ({names[i]}) cannot be loaded, left out: {reason}")

    try:
        futs = {
            executor.submit(
                check_patient,
                cfg,
                specs[i],
                names[i],
                str(anatomy_file(resume, names[i])),
                key=f"jaxcath-load-{i}-{token}",
            ): i
            for i in todo
        }
        for fut in executor.as_completed(futs):  # serially: each loaded here, when its turn comes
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

    def finish(run, i):
        finish_patient(run, cfg.output.figures, command, len(specs))
        state.mark(f"patient-{names[i]}", _record(names[i], specs[i], cfg.fit))

    pending = None
    with ThreadExecutor(1, thread_name_prefix="jaxcath-write") as pool:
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


def run_cohort_folder(
    cfg, specs: list[str], folder, executor: Executor | None = None, log=print, command: str = ""
) -> list:
    """A cohort streamed into a claimed folder (:class:`~jaxcath.output.staging.RunFolder`):
    each patient's run folder (:func:`run_patient`) serially or, on a remote ``executor`` (a
    :class:`~jaxcath.execute.DaskExecutor`), as tasks, each recorded in the cohort's resume
    state as it finishes, then the cohort's own files from the patients' folders as written
    (:func:`~jaxcath.output.load.load_run`), so a serial, a distributed and a resumed cohort
    write the same ``cohort.csv``. Every patient is loaded first (:func:`_first_pass`); one
    that cannot be is a :class:`~jaxcath.study.cohort.FailedPatient` in the results
    (``cohort.on_error=skip``) or ends the cohort before anything is solved (``stop``). Returns
    the patients' results; the caller commits the folder and closes ``executor``."""
    executor = executor if executor is not None else SerialExecutor()
    check_cohort_config(cfg.aorta, len(specs))
    _check_files(specs)
    names = patient_names(specs)
    stage = Path(folder.staging)
    clean = type(cfg.output)()
    # the cohort table (what to do with a patient that cannot be loaded) decides no result
    fp = hashlib.sha256(to_toml(dataclasses.replace(cfg, output=clean, cohort=type(cfg.cohort)())).encode()).hexdigest()
    # resolved after the fingerprint and recorded per patient: a rerun with patients added or
    # removed keeps those it has, unless the resolved size classes changed (they are redone)
    cfg = cohort_config(cfg, len(specs))
    # the configuration decides the results; each finished patient is recorded by its folder
    # name, spec and size classes
    state = RunState(stage, {"fingerprint": fp}, what="configuration")
    state.start()
    wanted = {n: _key(_record(n, sp, cfg.fit)) for n, sp in zip(names, specs)}
    _drop_other_patients(stage, wanted, state)
    todo = [i for i in range(len(specs)) if not _finished(stage, state, names[i], wanted[names[i]])]
    resumed = len(specs) - len(todo)
    if resumed:
        log(f"cohort: {resumed} of {len(specs)} patients finished before, resumed")
    t0 = time.perf_counter()
    remote = executor.remote and bool(todo)  # a Dask cluster starts only when there is work for it
    where = stage.resolve()  # a worker elsewhere resolves a relative path against its own directory
    token = hashlib.sha256(f"{fp}\0{where}".encode()).hexdigest()[:16]  # this cohort's tasks only
    if remote:
        log(f"cohort: {len(todo)} patients as tasks on {executor.name} ({executor.workers} workers)")
    resume = where / RESUME_DIR
    resume.mkdir(exist_ok=True)
    loads, failed = _first_pass(cfg, specs, names, todo, resume, log, executor if remote else SerialExecutor(), token)
    run = [i for i in todo if i not in failed]
    keep = {i: str(anatomy_file(resume, names[i])) for i in run}
    if remote and run:
        futs = {
            executor.submit(
                run_patient,
                cfg,
                specs[i],
                names[i],
                str(where),
                cfg.output.figures,
                command,
                len(specs),
                keep[i],
                loads[i],
                key=f"jaxcath-patient-{i}-{token}",
                retries=2,
            ): i
            for i in run
        }
        for fut in executor.as_completed(futs):
            fut.result()  # a task's error is raised here, as in the serial run
            i = futs[fut]
            state.mark(f"patient-{names[i]}", _record(names[i], specs[i], cfg.fit))
    else:
        _serial_patients(cfg, specs, names, run, stage, state, log, command, keep, loads)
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
        extra={"cluster": executor.name, "patients_resumed": resumed},
    )
    return results
