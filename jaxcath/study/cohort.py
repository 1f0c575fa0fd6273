"""Cohorts: one design study over several patients.

:func:`run_cohort` runs the study on each patient (:func:`~jaxcath.study.sweep.run_sweep`,
the same compiled program for every patient of a size class), and
:func:`~jaxcath.commands.cohort_folder.write_cohort` writes one folder holding each patient's
complete run folder and the cohort table ``cohort.csv``: each configuration's eq. (11) score
per patient, its mean and its worst case, and the configuration a manufacturer would pick for
the whole group.

The pick is the configuration with the best (lowest) worst-case score over the patients that
every patient can take (a score in each), ties broken by the mean: one catheter that is
acceptable for everybody rather than the best on average. Eq. (11) normalises ``d_p`` and
``theta`` by their maxima over configurations within each patient, so a score is relative to
that patient's configurations; the table also keeps each patient's rank.

Every patient's anatomy is loaded (units, repair, centre line) before any is solved: a patient
whose mesh cannot be loaded is a :class:`FailedPatient` (empty scores, the reason in the
notes) and the others are solved (``cohort.on_error=skip``), or the cohort stops there, before
anything is solved (``cohort.on_error=stop``).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..anatomy.load import anatomy_name, load_anatomy
from ..anatomy.synthaorta import available_cases, resolve_dataset
from ..config import AortaConfig, CohortConfig, SweepConfig
from ..errors import JaxcathError, one_line
from ..meshes.io import MESH_EXTENSIONS as MESH_SUFFIXES
from .stages import auto_size_classes
from .sweep import run_sweep, stage_progress

__all__ = [
    "CohortTable",
    "FailedPatient",
    "expand_patients",
    "distinct_names",
    "patient_names",
    "run_cohort",
    "cohort_table",
    "load_patient",
    "patient_config",
    "load_failure",
    "check_cohort_config",
    "cohort_config",
    "check_left_out",
    "solved",
    "failed_warning",
    "cohort_summary",
]

#: File names a patient's run folder may not take (they are the cohort's own files).
RESERVED = {"cohort.csv", "cohort.json", "cohort.png", "cohort_report.html"}


def expand_patients(specs: list[str]) -> list[str]:
    """Anatomy specs, one per patient, from what the user typed.

    ``synthaorta:PATH`` without ``#N`` means every case in the dataset folder; a folder means
    every mesh file in it (sorted); anything else (a mesh file, ``synthaorta:PATH#N``,
    ``builtin``) is one patient.
    """
    out: list[str] = []
    for spec in specs:
        if spec.startswith("synthaorta:") and not re.search(r"#\s*\d+\s*$", spec):
            folder = resolve_dataset(spec[len("synthaorta:") :])
            cases = available_cases(folder)
            if not cases:
                raise JaxcathError(f"{spec}: no SynthAorta cases (MeshNodes/MeshNodes_N.bin) in '{folder}'")
            out += [f"synthaorta:{folder}#{n}" for n in cases]
        elif spec != "builtin" and not spec.startswith(("builtin:", "synthaorta:")) and Path(spec).is_dir():
            files = sorted(p for p in Path(spec).iterdir() if p.suffix.lower() in MESH_SUFFIXES)
            if not files:
                raise JaxcathError(f"{spec}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
            out += [str(p) for p in files]
        else:
            out.append(spec)
    if len(out) < 1:
        raise JaxcathError("cohort: name at least one patient with --patients")
    return out


def distinct_names(bases: list[str]) -> list[str]:
    """``bases`` made distinct: a name already taken (or one of the cohort's own files) gets
    ``-2``, ``-3``, ..."""
    used, out = set(RESERVED), []
    for base in bases:
        k = 1
        while (base if k == 1 else f"{base}-{k}") in used:
            k += 1
        out.append(base if k == 1 else f"{base}-{k}")
        used.add(out[-1])
    return out


def patient_names(specs: list[str]) -> list[str]:
    """One distinct run-folder name per patient: ``synthaorta-2``, a file's stem, ``builtin-3``
    (:func:`distinct_names` of :func:`~jaxcath.anatomy.load.anatomy_name`)."""
    return distinct_names([anatomy_name(spec) for spec in specs])


def check_cohort_config(aorta: AortaConfig, n_patients: int) -> None:
    """One line when a key meant for one anatomy is set for a cohort of several."""
    if n_patients > 1 and (aorta.centerline or aorta.start):
        key = "aorta.centerline" if aorta.centerline else "aorta.start/end"
        raise JaxcathError(
            f"{key} is for one anatomy, but the cohort has {n_patients} patients; leave it empty "
            "so each patient's centre line is found from its own mesh"
        )


def cohort_config(cfg: SweepConfig, n_patients: int) -> SweepConfig:
    """The configuration each of a cohort's patients runs: ``fit.size_classes=0`` resolved for
    the whole cohort (:func:`~jaxcath.study.stages.auto_size_classes`), so every patient of a
    large cohort gets the faster classes and its folder's ``config.toml`` says which."""
    if cfg.fit.size_classes:
        return cfg
    return dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, size_classes=auto_size_classes(cfg, n_patients)))


@dataclass(frozen=True)
class FailedPatient:
    """A cohort patient whose anatomy could not be loaded: ``reason`` is the one-line error
    (it names the file). It stands in the cohort's list of results where that patient's
    :class:`~jaxcath.study.sweep.SweepResult` would be: a column of empty scores, left out of
    the mean, the worst case and the pick, like a patient without positions."""

    name: str
    source: str
    reason: str


def solved(results) -> list:
    """The patients of ``results`` that were solved (not :class:`FailedPatient`)."""
    return [r for r in results if not isinstance(r, FailedPatient)]


def patient_config(cfg: SweepConfig, aorta) -> SweepConfig:
    """The configuration that reruns patient ``aorta`` alone (``aorta.mesh`` names it; the
    ``cohort`` table, which decides nothing about one patient's results, at its defaults)."""
    return dataclasses.replace(cfg, aorta=dataclasses.replace(cfg.aorta, mesh=aorta.source), cohort=type(cfg.cohort)())


def load_patient(cfg: SweepConfig, spec: str, name: str, progress: bool | None = None):
    """Patient ``spec``'s anatomy named ``name``, and the configuration that reruns that
    patient alone (:func:`patient_config`). ``progress``: a one-step bar (default
    ``output.progress``)."""
    with stage_progress(
        f"{name}: loading the anatomy (units, repair, centre line)",
        cfg.output.progress if progress is None else progress,
    ):
        a = dataclasses.replace(load_anatomy(cfg.aorta, mesh=spec), name=name)
    return a, patient_config(cfg, a)


def load_failure(exc: Exception) -> str:
    """The one-line reason a patient's anatomy could not be loaded: a
    :class:`~jaxcath.errors.JaxcathError`'s message, or an unexpected error named as such."""
    if isinstance(exc, JaxcathError):
        return str(exc)
    return f"unexpected {type(exc).__name__} while loading it ({one_line(exc, 160)}); please report it"


def stop_line(cohort: CohortConfig, i: int, n: int, spec: str, reason: str) -> JaxcathError:
    """The error that ends a cohort at patient ``i`` (of ``n``) with ``cohort.on_error=stop``."""
    return JaxcathError(
        f"cohort patient {i + 1} of {n} ({spec}): {reason}; nothing was solved (cohort.on_error="
        f"{cohort.on_error}; with skip the other patients are solved and this one is reported)"
    )


def failed_warning(results) -> str:
    """One line naming the patients of ``results`` that could not be loaded (empty if none)."""
    failed = [r for r in results if isinstance(r, FailedPatient)]
    if not failed:
        return ""
    more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
    return (
        f"{len(failed)} of {len(results)} patients could not be loaded and have no scores (cohort.json says "
        f"why): {failed[0].name}: {failed[0].reason}{more}"
    )


def cohort_summary(t: CohortTable, results) -> list[str]:
    """What ``jaxcath cohort`` prints at the end: the size and times, the top 10 by worst case
    with each patient's score, and the pick (``results``: the solved patients)."""
    lines = [
        f"{len(results)} patients, {sum(r.n_problems for r in results)} problems, "
        f"{sum(r.n_lanes for r in results)} lanes; fit {sum(r.timings_s.get('fit', 0) for r in results):.1f} s, "
        f"compile {sum(r.timings_s.get('compile', 0) for r in results):.1f} s (summed over patients)",
        f"{'':>4}  {'name':<14} " + " ".join(f"{p[:12]:>12}" for p in t.patients) + f" {'mean':>7} {'worst':>7}",
    ]
    for n, i in enumerate(t.order[:10], start=1):
        lines.append(
            f"{n:>4}  {t.names[i]:<14} "
            + " ".join(f"{v:12.4f}" for v in t.score[i])
            + f" {t.mean[i]:7.4f} {t.worst[i]:7.4f}"
        )
    lines.append(
        f"pick for the whole cohort: {t.names[t.pick]} (best worst-case score, {t.worst[t.pick]:.4f})"
        if t.pick >= 0
        else "no configuration fits every patient"
    )
    return lines


def all_failed(failed: dict) -> JaxcathError:
    """The error when no patient of a cohort could be loaded (``failed``: index -> reason)."""
    first = failed[min(failed)]
    return JaxcathError(
        f"no patient of the cohort could be loaded: {first}"
        + (f" (and {len(failed) - 1} more patients)" if len(failed) > 1 else "")
    )


def run_cohort(cfg: SweepConfig, specs: list[str], log=print):
    """Load every patient of ``specs`` and run the study on each, one after the other, in
    memory (``jaxcath cohort`` streams each into its folder instead, serially or on a Dask
    cluster; the results are the same). ``log`` gets one line per loading note and each
    patient left out.

    Returns the list of :class:`~jaxcath.study.sweep.SweepResult` (one per patient, in order), with
    unique patient names.
    """
    check_cohort_config(cfg.aorta, len(specs))
    cfg = cohort_config(cfg, len(specs))
    loaded: list = []
    for i, (spec, name) in enumerate(zip(specs, patient_names(specs))):  # every anatomy before any solve
        try:
            loaded.append(load_patient(cfg, spec, name))
        except Exception as exc:  # noqa: BLE001 - one patient's mesh must not end the others' study
            if cfg.cohort.on_error == "stop" and isinstance(exc, JaxcathError):
                raise stop_line(cfg.cohort, i, len(specs), spec, str(exc)) from None
            if cfg.cohort.on_error == "stop":
                raise
            loaded.append(FailedPatient(name, spec, load_failure(exc)))
            log(f"  {name}: not loaded, left out of the cohort: {loaded[-1].reason}")
    failed = {i: p.reason for i, p in enumerate(loaded) if isinstance(p, FailedPatient)}
    if len(failed) == len(specs):
        raise all_failed(failed)
    results = []
    for p in loaded:
        if isinstance(p, FailedPatient):
            results.append(p)
            continue
        a, pcfg = p
        for line in a.notes:
            log(f"  {a.name}: {line}")
        results.append(run_sweep(pcfg, a, allow_short=len(specs) > 1))
    check_left_out(results, log)
    return results


def check_left_out(results, log=print) -> None:
    """One ``log`` line per patient without positions (left out of the pick), and one error
    line when that is every solved patient (:class:`FailedPatient` entries are reported where
    they fail)."""
    results = solved(results)
    for r in results:
        if r.n_problems == 0:
            log(f"  {r.aorta.name}: {r.aorta.notes[-1]}; left out of the cohort's pick")
    if results and all(r.n_problems == 0 for r in results):
        raise JaxcathError(
            f"aorta '{results[0].aorta.name}': {results[0].aorta.notes[-1].split(': no positions')[0]}"
            " (and so is every other patient's)"
        )


@dataclass(frozen=True)
class CohortTable:
    """Eq. (11) per configuration across patients.

    names : (C,) str; patients : (P,) names; score : (C, P), NaN where a patient cannot take
    that configuration (or its fits failed there); rank : (C, P), each patient's own rank;
    mean, worst : (C,); complete : (C,) bool, a score for every patient who has one at all;
    order : (C,) configuration indices best first (worst case, then mean); pick : int, the
    first of ``order``, -1 if no configuration is complete; left_out : (P,) bool, patients
    whose centre line is shorter than every catheter (no positions, so no scores) or that could
    not be loaded (``failed``): they are reported, and left out of the mean, the worst case and
    the pick; failed : (P,) bool, patients that could not be loaded (:class:`FailedPatient`).
    """

    names: np.ndarray
    patients: list
    score: np.ndarray
    rank: np.ndarray
    mean: np.ndarray
    worst: np.ndarray
    complete: np.ndarray
    order: np.ndarray
    pick: int
    left_out: np.ndarray
    failed: np.ndarray | None = None


def cohort_table(results) -> CohortTable:
    """The :class:`CohortTable` of a cohort's results (one :class:`~jaxcath.study.sweep.SweepResult`
    per patient, the same configurations in each, or a :class:`FailedPatient`)."""
    ref = solved(results)[0]
    failed = np.array([isinstance(r, FailedPatient) for r in results])
    C = len(ref.scores.score)
    score = np.stack([np.full(C, np.nan) if f else r.scores.score for r, f in zip(results, failed)], axis=1)
    rank = np.stack([np.zeros(C, int) if f else r.scores.rank for r, f in zip(results, failed)], axis=1)
    left_out = np.array([f or int(np.sum(r.scores.positions)) == 0 for r, f in zip(results, failed)])
    used = score[:, ~left_out]
    complete = np.all(np.isfinite(used), axis=1) & (used.shape[1] > 0)
    with np.errstate(invalid="ignore"):
        mean = np.where(complete, np.nanmean(np.where(np.isfinite(used), used, np.nan), axis=1), np.nan)
        worst = np.where(complete, np.nanmax(np.where(np.isfinite(used), used, -np.inf), axis=1), np.nan)
    key_w = np.where(complete, worst, np.inf)
    key_m = np.where(complete, mean, np.inf)
    order = np.lexsort((key_m, key_w))
    pick = int(order[0]) if complete.any() else -1
    return CohortTable(
        names=np.asarray(ref.batch.names).astype(str),
        patients=[r.name if f else r.aorta.name for r, f in zip(results, failed)],
        score=score,
        rank=rank,
        mean=mean,
        worst=worst,
        complete=complete,
        order=order,
        pick=pick,
        left_out=left_out,
        failed=failed,
    )
