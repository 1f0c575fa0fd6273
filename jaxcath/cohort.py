"""Cohorts: one design study over several patients, solved in one batch.

:func:`run_cohort` loads every patient's anatomy, solves all (patient, configuration,
position) problems in the same lanes (:func:`~jaxcath.sweep.run_study`) and
:func:`write_cohort` writes one folder holding each patient's complete run folder and the
cohort table ``cohort.csv``: each configuration's eq. (11) score per patient, its mean and its
worst case, and the configuration a manufacturer would pick for the whole group.

The pick is the configuration with the best (lowest) worst-case score over the patients that
every patient can take (a score in each), ties broken by the mean: one catheter that is
acceptable for everybody rather than the best on average. Eq. (11) normalises ``d_p`` and
``theta`` by their maxima over configurations within each patient, so a score is relative to
that patient's configurations; the table also keeps each patient's rank.
"""

from __future__ import annotations

import csv
import dataclasses
import re
import json
from pathlib import Path

import numpy as np

from .anatomy import anatomy_name, load_anatomy
from .config import SweepConfig
from .errors import JaxcathError
from .mesh_io import MESH_EXTENSIONS as MESH_SUFFIXES

__all__ = ["expand_patients", "patient_names", "run_cohort", "cohort_table", "write_cohort"]

#: File names a patient's run folder may not take (they are the cohort's own files).
_RESERVED = {"cohort.csv", "cohort.json", "cohort.png"}


def expand_patients(specs: list[str]) -> list[str]:
    """Anatomy specs, one per patient, from what the user typed.

    ``synthaorta:PATH`` without ``#N`` means every case in the dataset folder; a folder means
    every mesh file in it (sorted); anything else (a mesh file, ``synthaorta:PATH#N``,
    ``builtin``) is one patient.
    """
    out: list[str] = []
    for spec in specs:
        if spec.startswith("synthaorta:") and not re.search(r"#\s*\d+\s*$", spec):
            from .synthaorta import available_cases, resolve_dataset

            folder = resolve_dataset(spec[len("synthaorta:"):])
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


def patient_names(specs: list[str]) -> list[str]:
    """One distinct run-folder name per patient: ``synthaorta-2``, a file's stem, ``builtin-3``;
    a name already taken (or one of the cohort's own files) gets ``-2``, ``-3``, ..."""
    used, out = set(_RESERVED), []
    for spec in specs:
        base, k = anatomy_name(spec), 1
        while (base if k == 1 else f"{base}-{k}") in used:
            k += 1
        out.append(base if k == 1 else f"{base}-{k}")
        used.add(out[-1])
    return out


def run_cohort(cfg: SweepConfig, specs: list[str], log=print, check=None):
    """Load every patient of ``specs`` and solve the study on all of them at once.

    ``check``, if given, is called with the loaded anatomies before the solve (the CLI prints
    the study's size there and refuses one past the memory limit).

    Returns the list of :class:`~jaxcath.sweep.SweepResult` (one per patient, in order), with
    unique patient names.
    """
    import time

    from .sweep import run_study

    if len(specs) > 1 and (cfg.aorta.centerline or cfg.aorta.start):
        key = "aorta.centerline" if cfg.aorta.centerline else "aorta.start/end"
        raise JaxcathError(f"{key} is for one anatomy, but the cohort has {len(specs)} patients; leave it empty "
                           "so each patient's centre line is found from its own mesh")
    t0 = time.perf_counter()
    aortas = []
    for spec, name in zip(specs, patient_names(specs)):
        a = dataclasses.replace(load_anatomy(cfg.aorta, mesh=spec), name=name)
        for line in a.notes:
            log(f"  {name}: {line}")
        aortas.append(a)
    if check is not None:
        check(aortas)
    results = run_study(cfg, aortas, t_aorta=time.perf_counter() - t0)
    for r in results:  # each run folder's config.toml reruns that patient alone
        r.cfg = dataclasses.replace(cfg, aorta=dataclasses.replace(cfg.aorta, mesh=r.aorta.source))
    return results


def cohort_table(results) -> dict:
    """Per configuration across patients.

    Returns
    -------
    dict with ``names`` (C,), ``patients`` (P,), ``score`` (C, P) (NaN where a patient cannot
    take that configuration), ``rank`` (C, P), ``mean`` (C,), ``worst`` (C,), ``complete``
    (C,) bool (a score for every patient), ``order`` (C,) configuration indices best first
    (worst case, then mean), ``pick`` (int, the first of ``order``; -1 if none is complete).
    """
    score = np.stack([r.scores["score"] for r in results], axis=1)
    rank = np.stack([r.scores["rank"] for r in results], axis=1)
    complete = np.all(np.isfinite(score), axis=1)
    with np.errstate(invalid="ignore"):
        mean = np.where(complete, np.nanmean(np.where(np.isfinite(score), score, np.nan), axis=1), np.nan)
        worst = np.where(complete, np.nanmax(np.where(np.isfinite(score), score, -np.inf), axis=1), np.nan)
    key_w = np.where(complete, worst, np.inf)
    key_m = np.where(complete, mean, np.inf)
    order = np.lexsort((key_m, key_w))
    pick = int(order[0]) if complete.any() else -1
    return {"names": np.asarray(results[0].batch.names).astype(str), "patients": [r.aorta.name for r in results],
            "score": score, "rank": rank, "mean": mean, "worst": worst, "complete": complete,
            "order": order, "pick": pick}


def write_cohort(results, root: str | Path = "outputs", run_id: str = "", figures: bool = True,
                 folder=None) -> Path:
    """Write ``root/<run-id>/`` with ``cohort.csv``, ``cohort.json``, ``cohort.png`` and one complete
    run folder per patient; all of it appears at once or not at all.

    ``run_id`` empty means ``cohort-<time>-<random>``; ``folder`` is a
    :class:`~jaxcath.staging.RunFolder` claimed before the work (then ``root`` and ``run_id``
    are not used). Returns the folder's path.
    """
    from .staging import claim_run_folder

    folder = folder if folder is not None else claim_run_folder(root, run_id, prefix="cohort-")
    return folder.fill(lambda staging, name: _write_cohort_contents(results, staging, name, figures))


def _best_name(r) -> str | None:
    ranked = np.nonzero(r.scores["ranked"])[0]
    return str(r.batch.names[ranked[np.argmin(r.scores["rank"][ranked])]]) if len(ranked) else None


def _write_cohort_contents(results, tmp: Path, run_id: str, figures: bool) -> None:
    from .rundir import trust_note, write_run

    for r in results:
        write_run(r, tmp, r.aorta.name, figures=figures)
    t = cohort_table(results)
    _write_table(t, results, tmp / "cohort.csv")
    pick = t["pick"]
    summary = {
        "run_id": run_id,
        "patients": [{"name": r.aorta.name, "source": r.aorta.source, "problems": int(r.n_problems),
                      "centerline_length_mm": round(float(r.aorta.centerline_length_mm), 1),
                      "best": _best_name(r)} for r in results],
        "pick": None if pick < 0 else {"name": t["names"][pick], "worst_score": float(t["worst"][pick]),
                                       "mean_score": float(t["mean"][pick])},
        "pick_rule": "lowest worst-case eq. (11) score over the patients, ties by the mean",
        "configurations_complete": int(t["complete"].sum()),
        "notes": [f"{r.aorta.name}: {note}" for r in results if (note := trust_note(r))],
        "timings_s": {k: round(float(v), 3) for k, v in results[0].timings_s.items()
                      if k in ("aorta", "compile", "fit")},
    }
    (tmp / "cohort.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        plot_cohort(t, tmp / "cohort.png")


def _write_table(t: dict, results, path: Path) -> None:
    pats = t["patients"]
    cols = (["order", "name", "family", "lengths_mm"] + [f"score_{p}" for p in pats] + [f"rank_{p}" for p in pats]
            + ["mean_score", "worst_score", "pick"])
    cfgs = results[0].batch.configurations
    with open(path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols)
        for n, i in enumerate(t["order"], start=1):
            wr.writerow([n if t["complete"][i] else "", t["names"][i], cfgs[i].family, cfgs[i].lengths_label]
                        + [f"{v:.6g}" for v in t["score"][i]] + [int(v) for v in t["rank"][i]]
                        + [f"{t['mean'][i]:.6g}", f"{t['worst'][i]:.6g}", int(i == t["pick"])])


def plot_cohort(t: dict, path: Path, top: int = 20) -> None:
    """Figure: the ``top`` configurations by worst case; per patient score, mean and worst."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = [i for i in t["order"] if t["complete"][i]][:top]
    P = len(t["patients"])
    fig, ax = plt.subplots(figsize=(8.5, 0.32 * len(idx) + 1.6))
    y = np.arange(len(idx))[::-1]
    ax.barh(y, t["worst"][idx], color="0.85", label="worst case")
    markers = "osD^v<>ph*"
    for p in range(P):
        ax.scatter(t["score"][idx, p], y, s=18, marker=markers[p % len(markers)], zorder=3,
                   label=t["patients"][p])
    ax.scatter(t["mean"][idx], y, marker="|", s=160, color="k", zorder=4, label="mean")
    ax.set_yticks(y, [("* " if i == t["pick"] else "") + t["names"][i] for i in idx], fontsize=8)
    ax.set_xlabel("eq. (11) score (lower is better)")
    ax.set_title(f"cohort of {P}: top {len(idx)} configurations by worst case (* = pick)", fontsize=9)
    finite = t["score"][idx][np.isfinite(t["score"][idx])]
    if finite.size:
        ax.set_xlim(0.9 * finite.min(), 1.03 * max(finite.max(), np.nanmax(t["worst"][idx])))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
