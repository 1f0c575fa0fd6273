"""The sweep's named stages, each a public function of typed values (as MJX's ``forward``
chains its stages):

1. :func:`build_problems` - configurations x patients x positions, the padded device data;
2. :func:`make_solver` - the compiled chunk program (:class:`~jaxcath.fit.runner.LaneSolver`);
3.-4b. :func:`~jaxcath.study.fitting.fit_problems` - every problem from each geometric start,
   then from its neighbours' solutions, the best kept and finished (:mod:`~jaxcath.study.fitting`);
   then :func:`fix_roll` - each solution's roll gauge fixed (the same shape);
5. :func:`pose_centerlines` - the catheters' centre-line points at the kept solutions;
6. :func:`penetrate_patient` - eq. (10) on one patient's surface;
7. :func:`score_patient` - eq. (11) for that patient.

:func:`~jaxcath.study.sweep.run_study` is their chain; ``benchmarks/fit_vs_slsqp.py`` runs
stages 1-4 on a sample.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike

from ..anatomy.aorta import Aorta
from ..catheter.design import Configuration, DesignBatch, enumerate_configurations, make_configuration, pack_designs
from ..catheter.kinematics import canonical_roll, chain_points
from ..catheter.mesh import MeshBatch, mesh_template
from ..config import FitConfig, PenetrationConfig, ScoreConfig, SweepConfig
from ..errors import JaxcathError
from ..fit.initial import positions
from ..fit.problem import SweepData, centerline_offsets, make_sweep_data, window_size
from ..fit.runner import LaneSolver
from ..fit.solution import FitOptions, Solutions
from ..meshes.scene import Penetration, check_watertight
from ..polyline import arc_length
from .estimate import count_configurations, design_lengths
from .penetration import penetrate
from .score import Scores, failed_problems, score_configurations

__all__ = [
    "Problems",
    "SpacePads",
    "build_problems",
    "design_space_pads",
    "make_solver",
    "sweep_designs",
    "fix_roll",
    "pose_centerlines",
    "penetrate_patient",
    "score_patient",
    "fit_dtype",
]


class Problems(NamedTuple):
    """Every (patient, configuration, position) problem of a study, and the data they share.

    configs : the configurations; batch : their padded topology; centerlines : per patient,
    (M_p, 3) mm; patient, c, j : (N,) int, patient, configuration and position (index into
    the patient's centre line) of each problem, grouped by patient; jg : (N,) int, the
    position in the stacked centre lines; data : the device arrays; window : T (static);
    dtype : the fit's dtype; short : one line per patient whose centre line is shorter than
    every catheter (it has no problems), empty for the others; classes : the solver's size
    classes, (P, T) each (:func:`size_classes`; empty: one program for all), and
    config_class : (C,) int, each configuration's class.
    """

    configs: list[Configuration]
    batch: DesignBatch
    centerlines: list[np.ndarray]
    patient: np.ndarray
    c: np.ndarray
    j: np.ndarray
    jg: np.ndarray
    data: SweepData
    window: int
    dtype: DTypeLike
    short: tuple[str, ...] = ()
    classes: tuple = ()
    config_class: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.c)

    def subset(self, idx: np.ndarray) -> Problems:
        """The problems ``idx`` (an index or mask array), sharing the data and the compiled shapes."""
        return self._replace(patient=self.patient[idx], c=self.c[idx], j=self.j[idx], jg=self.jg[idx])


class SpacePads(NamedTuple):
    """Pad sizes that hold every configuration of a design space (:func:`design_space_pads`).

    C : configurations (rounded up to a multiple of 64 below 100,000); P : catheter samples;
    V : mesh vertices and R : mesh rings (at one mesh resolution); L : the longest catheter,
    mm, rounded up.
    """

    C: int
    P: int
    V: int
    R: int
    L: int


def fit_dtype(fit: FitConfig) -> DTypeLike:
    """The fit's dtype as a JAX scalar type (``fit.array_dtype``, checked). float64 needs JAX's
    64-bit mode, which is global state: the library never switches it on by itself (the CLI does,
    for ``fit.dtype=float64``)."""
    if not fit.needs_x64:
        return jnp.float32
    if not jax.config.read("jax_enable_x64"):  # read: the attribute is added at run time
        raise JaxcathError(
            "fit.dtype=float64 needs JAX's 64-bit mode; call jax.config.update('jax_enable_x64', "
            "True) before the first JAX computation (the jaxcath command does this itself)"
        )
    return jnp.float64


def sweep_designs(cfg: SweepConfig) -> tuple[list[Configuration], DesignBatch, SpacePads]:
    """A sweep's configurations (``design.only`` applied), their padded topology as
    :func:`build_problems` packs it (to the design space's sizes) and those sizes
    (:func:`design_space_pads`)."""
    K = cfg.design.max_actuators
    space = design_space_pads(cfg)
    configs = enumerate_configurations(cfg.components, cfg.design)
    return configs, pack_designs(configs, cfg.design, n_parts=3 * K + 3, n_actuators=K, n_points=space.P), space


def build_problems(
    cfg: SweepConfig,
    aortas: list[Aorta],
    configs: list[Configuration] | None = None,
    n_points: int | None = None,
    window: int | None = None,
    allow_short: bool = False,
) -> Problems:
    """Stage 1: enumerate the configurations, find every position on every patient, and stack
    the padded data. A patient shorter than every catheter gets no problems and a line in
    ``short`` (a cohort goes on without it); if no patient has a problem, one line refuses it.

    ``configs`` replaces the enumeration; ``n_points`` and ``window`` pad the catheter samples
    and the aorta window to fixed sizes, so that batches of changing designs (``jaxcath
    optimize``'s iterations) share one compiled program. ``allow_short``: a study whose every
    patient is too short has no problems instead of being refused (one patient of a cohort)."""
    K = cfg.design.max_actuators
    if configs is None:  # a sweep: shapes of the whole design space, whichever subset it holds
        configs, batch, space = sweep_designs(cfg)
        n_configs, length = space.C, float(space.L)
        if (n_points or 0) > space.P:
            batch = pack_designs(configs, cfg.design, n_parts=3 * K + 3, n_actuators=K, n_points=n_points)
    else:
        n_configs, length = None, 0.0
        batch = pack_designs(configs, cfg.design, n_parts=3 * K + 3, n_actuators=K, n_points=n_points)
    cls = [a.centerline for a in aortas]
    p_of, c, j, short = [], [], [], []
    for p, (a, cl) in enumerate(zip(aortas, cls)):
        check_watertight(a.vertices, a.faces, a.name)
        pos = positions(cl, batch.length, first_position(a, cfg.components))
        too_short = sum(len(x) for x in pos) == 0
        short.append(
            f"its centre line ({arc_length(cl)[-1]:.0f} mm) is shorter than every catheter "
            f"({batch.length.min():.0f} mm or more): no positions, no scores"
            if too_short
            else ""
        )
        c.append(np.concatenate([np.full(len(x), i, np.int32) for i, x in enumerate(pos)]))
        j.append(np.concatenate(pos).astype(np.int32))
        p_of.append(np.full(len(c[-1]), p, np.int32))
    if all(short) and not allow_short:
        raise JaxcathError(
            f"aorta '{aortas[0].name}': {short[0].split(': no positions')[0]}"
            + (" (and so is every other patient's)" if len(aortas) > 1 else "")
        )
    p_of, c, j = np.concatenate(p_of), np.concatenate(c), np.concatenate(j)
    dtype = fit_dtype(cfg.fit)
    T = max(window_size(max(batch.length.max(), length), cls), window or 0)
    data = make_sweep_data(batch, cls, T, dtype, n_configs=n_configs)
    jg = (centerline_offsets(cls, T)[p_of] + j).astype(np.int32)
    classes, config_class = size_classes(cfg, batch, cls, T, length) if n_configs is not None else ((), None)
    return Problems(configs, batch, cls, p_of, c, j, jg, data, T, dtype, tuple(short), classes, config_class)


def first_position(aorta: Aorta, components) -> int:
    """Index of the first centre-line point where a catheter's proximal end lies wholly inside
    the vessel: at least the largest component radius (``components``, a ComponentsConfig)
    from every end face, so no part of the proximal end disk can poke through the access cap.
    The design space's radius, not a subset's, so every subset gets the same positions."""
    r = 0.5 * max(
        components.force.diameter_mm,
        components.ivus.diameter_mm,
        components.valve.diameter_mm,
        components.spacer.diameter_mm,
        components.actuator_diameter_mm,
    )
    ok = np.flatnonzero(aorta.end_clearance() >= r)
    return int(ok[0]) if len(ok) else len(aorta.centerline)


def auto_size_classes(cfg: SweepConfig, patients: int = 1) -> int:
    """``fit.size_classes=0``'s choice: 3 classes when the design space (``design.only``
    ignored) times the patients holds 1,000 configurations or more, else 1: each class costs
    one more compile, which pays only on large studies (measured in ``docs/large-sweeps.md``)."""
    n = count_configurations(cfg.components, replace(cfg.design, only=""))
    return 3 if n * max(1, patients) >= 1000 else 1


def size_classes(cfg: SweepConfig, batch, centerlines, T: int, longest: float) -> tuple[tuple, np.ndarray]:
    """The solver's size classes for a sweep of ``cfg``'s design space: ``(P, T)`` per class
    (catheter samples, window points) and each configuration's class (C,); ``longest`` (mm) is
    the design space's longest catheter (:func:`design_space_pads`'s ``L``).

    ``fit.size_classes`` classes (0: :func:`auto_size_classes`) split the design space's
    catheter lengths evenly; class b holds the configurations up to
    its length L_b, padded to ``1 + L_b / spacing + parts`` samples (no configuration that
    short has more) and to the window that length needs on these centre lines. The classes
    come from the design space (``design.only`` ignored) and the anatomy, so a configuration
    runs in the same program, with the same bits, whichever subset a sweep holds. Shorter
    catheters then skip most padding: each (point, window point) pair costs the same.
    """
    d = cfg.design
    n = cfg.fit.size_classes or auto_size_classes(cfg)
    P_full = batch.sample_part.shape[1]
    if n == 1:
        return ((P_full, T),), np.zeros(len(batch.length), np.int32)
    lengths = design_lengths(cfg.components, replace(d, only=""))
    lo, hi = float(lengths.min()), float(longest)
    bounds = [lo + (hi - lo) * (b + 1) / n for b in range(n - 1)] + [np.inf]
    n_parts = batch.part_length.shape[1]
    classes = []
    for Lb in bounds:
        P = P_full if not np.isfinite(Lb) else min(P_full, int(np.ceil(1 + Lb / d.point_spacing_mm)) + n_parts)
        classes.append((P, T if not np.isfinite(Lb) else min(T, window_size(Lb, centerlines))))
    config_class = np.searchsorted(np.array(bounds), batch.length - 1e-6).astype(np.int32)
    real = batch.sample_mask.sum(axis=1)
    if np.any(real > np.array([p for p, _ in classes])[config_class]):  # the bound above: never expected
        raise RuntimeError("size_classes: a configuration has more samples than its class holds")
    return tuple(classes), config_class


def design_space_pads(cfg: SweepConfig, mesh_resolution_mm: float | None = None) -> SpacePads:
    """The :class:`SpacePads` of ``cfg``'s design space (``design.only`` ignored), its mesh at
    ``mesh_resolution_mm`` (default ``design.mesh_resolution_mm``). Its longest member,
    family 1 with every actuator at the longest length, has the most of each."""
    import dataclasses
    import math

    d = cfg.design
    space = dataclasses.replace(d, only="")
    n = count_configurations(cfg.components, space)
    longest = make_configuration(1, (d.length_max_mm,) * d.max_actuators, (), cfg.components)
    pk = pack_designs([longest], d)
    t = mesh_template(longest, mesh_resolution_mm or d.mesh_resolution_mm)
    return SpacePads(
        C=-(-n // 64) * 64 if n < 100_000 else n,
        P=pk.sample_part.shape[1],
        V=len(t.s),
        R=len(t.ring_s),
        L=math.ceil(longest.length_mm),
    )


def make_solver(cfg: SweepConfig, problems: Problems) -> LaneSolver:
    """Stage 2: the chunk solver for these problems (compile it with ``.compile()``)."""
    cc = problems.config_class
    needed = np.unique(cc[problems.c]) if cc is not None else None  # none for a patient without problems
    return LaneSolver(
        problems.data,
        FitOptions.from_config(cfg.fit),
        problems.window,
        cfg.fit.chunk_size,
        cfg.design.max_actuators,
        workers=cfg.fit.workers or None,
        classes=problems.classes or None,
        config_class=cc,
        needed=needed,
    )


@jax.jit
def _canonical(q, w, actuator_length):
    return jax.vmap(canonical_roll)(q, w, actuator_length)


def fix_roll(problems: Problems, best: Solutions) -> Solutions:
    """Stage 4b: every kept solution moved to its canonical roll
    (:func:`~jaxcath.catheter.kinematics.canonical_roll`): the same centre line and objective,
    but the mesh of eq. (10) no longer depends on where the solver drifted along eq. (4)'s flat
    direction, so results (and their derivatives) are functions of the design alone."""
    dt = problems.dtype
    length = jnp.asarray(problems.batch.actuator_length[problems.c], dt)
    q, w = _canonical(jnp.asarray(best.q, dt), jnp.asarray(best.w, dt), length)
    return best._replace(q=np.array(q, np.asarray(best.q).dtype), w=np.array(w, np.asarray(best.w).dtype))


@jax.jit
def _centerlines(q, origin, w, part_length, part_actuator, sample_part, sample_s):
    return jax.vmap(chain_points)(q, origin, w, part_length, part_actuator, sample_part, sample_s)


def pose_centerlines(problems: Problems, best: Solutions) -> np.ndarray:
    """Stage 5: (N, P, 3) float64 mm, every kept solution's catheter centre line (NaN padding)."""
    d, c, dt = problems.data, problems.c, problems.dtype
    origin = np.asarray(d.aorta, np.float64)[problems.jg]
    # a copy: with a float64 fit, asarray would be a read-only view of the device buffer
    points = np.array(
        _centerlines(
            jnp.asarray(best.q, dt),
            jnp.asarray(origin, dt),
            jnp.asarray(best.w, dt),
            d.part_length[c],
            d.part_actuator[c],
            d.sample_part[c],
            d.sample_s[c],
        ),
        np.float64,
    )
    points[~problems.batch.sample_mask[c]] = np.nan
    return points


def penetrate_patient(
    penetration: PenetrationConfig, problems: Problems, meshes: MeshBatch, aorta: Aorta, p: int, best: Solutions
) -> Penetration:
    """Stage 6, for patient ``p`` (``best`` holds that patient's problems): eq. (10) per problem
    on its wall. Returns the penetration (N_p,) mm^2, the vertices outside the wall (N_p,) and
    those past a vessel end (N_p,)."""
    m = problems.patient == p
    cl = problems.centerlines[p]
    return penetrate(
        penetration, aorta.scene(), meshes, problems.batch, problems.c[m], cl[problems.j[m]], best, problems.dtype, cl
    )


def score_patient(score: ScoreConfig, problems: Problems, p: int, best: Solutions, penetration: np.ndarray) -> Scores:
    """Stage 7: eq. (11) per configuration for patient ``p``, its failed fits left unranked."""
    failed = failed_problems(best.status, best.objective, penetration)
    return score_configurations(
        problems.batch, problems.c[problems.patient == p], penetration, best.w, score.alpha, score.beta, failed
    )
