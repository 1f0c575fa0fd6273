"""What a study will cost, known before it runs: configurations, problems, memory, time.

:func:`count_configurations` counts the design space without enumerating it (a fine length
step can allow millions of configurations), :func:`estimate_study` adds the positions on each
anatomy's centre line, and :func:`check_budget` refuses, with one line, a study whose estimated
peak memory is past ``limits.memory_gib`` (by default 90% of this machine's memory).

The memory model is linear, fitted to peak resident sizes measured on the reference machine
for the streamed sweep (:mod:`.blocks`: one block of lanes and meshes at a time): a fixed part
(JAX, XLA, the compiled programs, the aorta scene), a part per configuration (its padded
topology), a part per problem (its solution, kept as flat arrays) and, for a run that writes
``trajectories.npz`` (up to 50,000 problems), every catheter's points. It errs high: the
default sweep is estimated at 1.74 GiB and peaked at 1.68 GiB; ``design.max_actuators=3
design.length_step_mm=5`` (6,447 configurations, 355,109 problems) at 2.4 GiB and peaked at
2.31 GiB (before streaming, every result was held: 1,001 configurations took 3.07 GiB).

:func:`estimate_run_folder` estimates the bytes a run folder takes on disk (for the one line a
full disk gives): ``results.zarr`` and ``trajectories.npz`` per problem, the aorta's PLY and
VTP surfaces per vertex and face, the best configurations' catheter files, the figures and
``report.html``. It errs high: the four-configuration test sweep is estimated at 21 MB and
takes 14 MB.
"""

from __future__ import annotations

import os
import re
from typing import NamedTuple

import numpy as np

from ..catheter.design import enumerate_configurations, grid_steps
from ..config import LimitsConfig
from ..errors import JaxcathError
from ..fit.initial import positions

__all__ = [
    "StudySize",
    "keeps_points",
    "design_lengths",
    "count_configurations",
    "estimate_study",
    "check_budget",
    "machine_memory_gib",
    "estimate_run_folder",
]

#: Memory model (GiB): fixed + per configuration + per problem.
MEM_FIXED_GIB = 1.5
MEM_PER_CONFIG_GIB = 0.06e-3
MEM_PER_PROBLEM_GIB = 1.5e-6
#: Catheter points per problem, held only for ``trajectories.npz`` (at most this many problems).
MEM_POINTS_PER_PROBLEM_GIB = 28.5e-6
POINTS_MAX_PROBLEMS = 50_000
#: Time model (s per problem: the fit on one core, eq. (10) in all); compilation when not
#: cached. Fitted to benchmarks/large.py on 2 cores (docs/large-sweeps.md): the paper's study
#: 4.9 s and 1.8 s, three actuators at 5 mm 317 s and 87 s.
FIT_S_PER_PROBLEM_CORE = 1.2e-3
PENETRATION_S_PER_PROBLEM = 0.25e-3
COMPILE_S = 20.0
#: Disk model (bytes): per problem in results.zarr and, with points, in trajectories.npz; per
#: aorta vertex and face (aorta.ply and aorta.vtp); per centre-line point of each of the
#: ``output.top`` catheter series; the PNG figures and report.html (4.8 MB of it plotly.js); a
#: margin. Measured on the built-in aorta (94,079 vertices): 1.9 kB and 0.8 kB per problem,
#: 6.9 MB of surfaces, 6.1 MB of figures.
DISK_STORE_PER_PROBLEM = 2000
DISK_POINTS_PER_PROBLEM = 1500
DISK_PER_VERTEX, DISK_PER_FACE = 24, 26
DISK_CATHETER_PER_POINT = 3000
DISK_FIGURES = 7.0e6
DISK_MARGIN = 1.25


class StudySize(NamedTuple):
    """The estimated size of a study.

    configurations : int; problems : int (configuration x position, all patients);
    lanes : int (problem x start, every pass, one finish lane each; the finish's re-runs of
    unconverged problems come on top); memory_gib : float, estimated peak resident memory;
    seconds : float, estimated fit and penetration time (compilation not included).
    """

    configurations: int
    problems: int
    lanes: int
    memory_gib: float
    seconds: float

    def describe(self) -> str:
        return (
            f"{self.configurations:,} configurations, {self.problems:,} problems, {self.lanes:,} solver lanes; "
            f"estimated peak memory {self.memory_gib:.1f} GiB, about {_duration(self.seconds)} "
            f"(+ up to {COMPILE_S:.0f} s compiling when the program is not cached)"
        )


def _duration(s: float) -> str:
    if s < 120:
        return f"{max(s, 1):.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.0f} h"


def _length_histogram(comps, design) -> tuple[np.ndarray, np.ndarray]:
    """Catheter lengths (mm) of the design space and how many configurations have each, as
    :func:`~jaxcath.catheter.design.enumerate_configurations` would enumerate them (without ``only``).

    Counts come from polynomial powers: the number of n-tuples of grid indices with index sum k
    is the k-th coefficient of ``(1 + x + ... + x^(n_L - 1))^n``.
    """
    n_l, lmin, step = grid_steps(design) + 1, design.length_min_mm, design.length_step_mm
    one = np.ones(n_l)
    sp, tip = comps.spacer.length_mm, comps.ivus.length_mm + comps.force.length_mm
    rigid = comps.valve.length_mm + tip
    limit = design.intrusion_limit_mm - 1e-9
    lengths, counts = [], []

    def power(n):
        out = np.ones(1)
        for _ in range(n):
            out = np.convolve(out, one)
        return out

    for n in range(design.min_actuators, design.max_actuators + 1):
        fixed = rigid + 2 * n * sp + n * lmin
        if tip < limit:  # family 1: only the IVUS and force sensor are distal to the valve
            h = power(n)
            k = np.nonzero(h)[0]
            lengths.append(fixed + step * k)
            counts.append(h[k])
        for m in range(1, n + 1):  # family 2: m actuators distal to the valve
            hd = power(m)
            kd = np.arange(len(hd))
            hd = np.where(tip + 2 * m * sp + m * lmin + step * kd < limit, hd, 0.0)
            h = np.convolve(power(n - m), hd)
            k = np.nonzero(h)[0]
            lengths.append(fixed + step * k)
            counts.append(h[k])
    if not lengths:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(lengths), np.concatenate(counts)


def keeps_points(mode: str, n_problems: float) -> bool:
    """Whether a run folder gets ``trajectories.npz`` with every catheter's points
    (``output.trajectories``: ``yes``, or ``auto`` up to :data:`POINTS_MAX_PROBLEMS` problems)."""
    return mode == "yes" or (mode == "auto" and n_problems <= POINTS_MAX_PROBLEMS)


def design_lengths(comps, design) -> np.ndarray:
    """The distinct catheter lengths (mm) of a design space (``design.only`` ignored), from the
    same counting as :func:`count_configurations`, without enumerating the configurations."""
    return _length_histogram(comps, design)[0]


def count_configurations(comps, design) -> int:
    """Number of configurations ``design`` allows (``design.only`` counts its names)."""
    if design.only.strip():
        return len(dict.fromkeys(w.strip() for w in design.only.split(",") if w.strip()))
    _, counts = _length_histogram(comps, design)
    return int(round(float(counts.sum())))


def estimate_study(cfg, centerlines) -> StudySize:
    """Estimate the size of ``cfg``'s study on anatomies with these centre lines ((M, 3) mm each)."""
    if cfg.design.only.strip():
        lengths = np.array([c.length_mm for c in enumerate_configurations(cfg.components, cfg.design)])
        counts = np.ones(len(lengths))
    else:
        lengths, counts = _length_histogram(cfg.components, cfg.design)
    C = float(counts.sum())
    N = float(sum(np.sum(counts * np.array([len(p) for p in positions(cl, lengths)])) for cl in centerlines))
    lanes = N * cfg.fit.lanes_per_problem
    cores = max(1, min(os.cpu_count() or 1, 8))
    npz = keeps_points(cfg.output.trajectories, N)
    mem = MEM_FIXED_GIB + MEM_PER_CONFIG_GIB * C + (MEM_PER_PROBLEM_GIB + npz * MEM_POINTS_PER_PROBLEM_GIB) * N
    K = max(1, cfg.design.max_actuators)
    secs = (
        FIT_S_PER_PROBLEM_CORE * N / cores * (lanes / max(N, 1)) / 4 * max(1.0, K / 2) + PENETRATION_S_PER_PROBLEM * N
    )
    return StudySize(int(round(C)), int(round(N)), int(round(lanes)), mem, secs)


def machine_memory_gib() -> float:
    """This machine's memory (GiB): physical memory, or the cgroup limit when lower."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(path).read().strip()
        except OSError:
            continue
        if re.fullmatch(r"\d+", text):
            total = min(total, int(text) / 2**30)
    return total


def memory_limit_gib(limits: LimitsConfig) -> tuple[float, str]:
    """The memory a study may use (GiB) and where the number comes from."""
    if limits.memory_gib > 0:
        return limits.memory_gib, "limits.memory_gib"
    return 0.9 * machine_memory_gib(), "90% of this machine's memory; raise it with limits.memory_gib"


def check_budget(limits: LimitsConfig, size: StudySize) -> None:
    """Raise a one-line :class:`JaxcathError` when ``size`` is past the memory limit."""
    limit, why = memory_limit_gib(limits)
    if size.memory_gib > limit:
        raise JaxcathError(
            f"design: this study has {size.configurations:,} configurations and {size.problems:,} problems and would "
            f"need about {size.memory_gib:,.1f} GiB, more than the {limit:.1f} GiB allowed ({why}); coarsen "
            "design.length_step_mm, lower design.max_actuators or pick configurations with design.only=..."
        )


def estimate_run_folder(cfg, aorta, size: StudySize | None = None) -> float:
    """Estimated bytes of the run folder of ``cfg``'s sweep on ``aorta`` (an
    :class:`~jaxcath.anatomy.aorta.Aorta`; ``size``: its :func:`estimate_study`, computed when
    not given), errs high (the module docstring)."""
    size = size if size is not None else estimate_study(cfg, [aorta.centerline])
    n = size.problems * (
        DISK_STORE_PER_PROBLEM + keeps_points(cfg.output.trajectories, size.problems) * DISK_POINTS_PER_PROBLEM
    )
    n += DISK_PER_VERTEX * len(aorta.vertices) + DISK_PER_FACE * len(aorta.faces)
    n += cfg.output.top * len(aorta.centerline) * DISK_CATHETER_PER_POINT
    n += DISK_FIGURES * bool(cfg.output.figures)
    return DISK_MARGIN * n
