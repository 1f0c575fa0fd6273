"""The configuration's schema: frozen dataclasses, their defaults and their range checks.

A config file is a TOML document whose tables mirror :class:`SweepConfig`; any value can be
overridden on the command line with dotted ``key=value`` arguments
(``design.max_actuators=1 score.alpha=0.5``). Unknown keys are rejected with the nearest valid
name; values are checked for type and range, and every error names the key.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import JaxcathError


@dataclass(frozen=True)
class ComponentConfig:
    """A rigid cylindrical component (Table I): ``diameter_mm`` and ``length_mm``, both mm."""

    diameter_mm: float
    length_mm: float

    def _check(self, key: str) -> None:
        _in_range(f"{key}.diameter_mm", self.diameter_mm, 0.0, 50.0, low_open=True)
        _in_range(f"{key}.length_mm", self.length_mm, 0.0, 500.0, low_open=True)


@dataclass(frozen=True)
class ComponentsConfig:
    """Catheter components of Table I; actuators are torus sections of ``actuator_diameter_mm``."""

    force: ComponentConfig = ComponentConfig(2.5, 20.0)
    ivus: ComponentConfig = ComponentConfig(2.5, 15.0)
    valve: ComponentConfig = ComponentConfig(6.0, 25.0)
    spacer: ComponentConfig = ComponentConfig(5.0, 5.0)
    actuator_diameter_mm: float = 5.0

    def _check(self, key: str) -> None:
        for name in ("force", "ivus", "valve", "spacer"):
            getattr(self, name)._check(f"{key}.{name}")
        _in_range(f"{key}.actuator_diameter_mm", self.actuator_diameter_mm, 0.0, 50.0, low_open=True)


@dataclass(frozen=True)
class DesignConfig:
    """Which configurations are enumerated, and the catheter model's resolution.

    Configurations follow the paper's families (1) f-i-v-n actuators and (2) f-i-m actuators-v-p
    actuators with ``min_actuators <= n <= max_actuators``, actuator lengths from
    ``length_min_mm`` to ``length_max_mm`` in ``length_step_mm`` steps, and the part distal to
    the valve (tip to the valve's distal edge) strictly shorter than ``intrusion_limit_mm``.
    ``only`` restricts the sweep to a comma-separated list of configuration names.
    """

    min_actuators: int = 1
    max_actuators: int = 2
    length_min_mm: float = 10.0
    length_max_mm: float = 90.0
    length_step_mm: float = 10.0
    intrusion_limit_mm: float = 75.0
    delta_mm: float = 20.0
    point_spacing_mm: float = 2.15
    mesh_resolution_mm: float = 1.1
    only: str = ""

    def _check(self, key: str) -> None:
        if self.min_actuators < 1:
            raise JaxcathError(f"{key}.min_actuators must be >= 1, got {self.min_actuators}")
        if self.max_actuators < self.min_actuators:
            raise JaxcathError(
                f"{key}.max_actuators ({self.max_actuators}) must be >= {key}.min_actuators ({self.min_actuators})"
            )
        if self.max_actuators > 4:
            raise JaxcathError(f"{key}.max_actuators must be <= 4, got {self.max_actuators}")
        for name in ("length_min_mm", "length_step_mm", "intrusion_limit_mm"):
            _positive(f"{key}.{name}", getattr(self, name))
        _in_range(f"{key}.length_max_mm", self.length_max_mm, 0.0, 1000.0, low_open=True)
        # the catheter's sample spacing and mesh resolution set every padded shape: below
        # 0.2 mm a catheter has thousands of points, above 10 mm an actuator is one segment
        _in_range(f"{key}.point_spacing_mm", self.point_spacing_mm, 0.2, 10.0)
        _in_range(f"{key}.mesh_resolution_mm", self.mesh_resolution_mm, 0.2, 10.0)
        _in_range(f"{key}.delta_mm", self.delta_mm, 0.0, 1000.0)
        if self.length_max_mm < self.length_min_mm:
            raise JaxcathError(f"{key}.length_max_mm must be >= {key}.length_min_mm")


@dataclass(frozen=True)
class AortaConfig:
    """The anatomy.

    ``mesh`` is ``"builtin"`` (the procedurally generated aorta of ``seed``), a surface mesh
    file (STL, OBJ, PLY, OFF, GLB, VTP, VTK) or ``"synthaorta:PATH#N"`` (case N of a SynthAorta
    dataset folder). ``centerline`` is an optional centre-line file (CSV with an ``x,y,z``
    header, NPY, or a VTP/VTK polyline) ordered from the access side to the valve; empty means
    extract it from the mesh (or take the SynthAorta skeleton). ``units`` (``auto``, ``mm``,
    ``cm``, ``m``, ``in``) applies to the mesh and the centre line; ``auto`` decides between mm
    and m from the anatomy's size (:func:`jaxcath.meshes.io.detect_units`).
    ``start`` / ``end`` are optional ``"x,y,z"`` seed points (mm) for the extraction.
    Relative paths are relative to the working directory.

    ``spacing_mm`` is the aorta centre-line resampling (Table II: 3.97 mm); ``mesh_spacing_mm``
    the built-in surface mesh's ring spacing.

    ``scale`` and ``radius_scale`` transform the anatomy after its centre line is found (for
    "what if this patient were larger" and for sensitivities): ``radius_scale`` moves every wall
    vertex away from (> 1) or towards (< 1) its nearest point of the centre line, so the lumen
    radius scales and the centre line stays; ``scale`` then scales the surface and the centre
    line uniformly about the centre of the centre line's bounding box. The centre line is not
    resampled, so the positions stay the same points of the vessel.
    """

    mesh: str = "builtin"
    centerline: str = ""
    units: Literal["auto", "mm", "cm", "m", "in"] = "auto"  # meshes.io.UNIT_MM, and auto
    start: str = ""
    end: str = ""
    seed: int = 0
    spacing_mm: float = 3.97
    mesh_spacing_mm: float = 0.6
    scale: float = 1.0
    radius_scale: float = 1.0

    def _check(self, key: str) -> None:
        if not self.mesh.strip():
            raise JaxcathError(f"{key}.mesh is empty; use 'builtin', a mesh file or 'synthaorta:PATH#N'")
        if self.centerline and (self.mesh == "builtin" or self.mesh.startswith("builtin:")):
            raise JaxcathError(f"{key}.centerline needs {key}.mesh (the built-in aorta has its own centre line)")
        for name in ("start", "end"):
            seed_point(f"{key}.{name}", getattr(self, name))
        if bool(self.start.strip()) != bool(self.end.strip()):
            raise JaxcathError(f"{key}.start and {key}.end go together: set both seed points or neither")
        if self.start.strip() and self.centerline:
            raise JaxcathError(
                f"{key}.start/end seed the centre-line extraction, but {key}.centerline "
                "gives the centre line; set one or the other"
            )
        if not 0 <= self.seed < 2**32:
            raise JaxcathError(f"{key}.seed must be an integer from 0 to {2**32 - 1}, got {self.seed}")
        # the upper bound against the centre line's length is checked when it is known (at
        # least 5 points); this range only keeps the numbers physical
        _in_range(f"{key}.spacing_mm", self.spacing_mm, 0.5, 100.0)
        _in_range(f"{key}.mesh_spacing_mm", self.mesh_spacing_mm, 0.1, 5.0)
        _in_range(f"{key}.scale", self.scale, 0.25, 4.0)
        _in_range(f"{key}.radius_scale", self.radius_scale, 0.25, 4.0)


#: Longest run id: a staging folder adds 5 characters, and names are at most 255 bytes.
RUN_ID_MAX = 128
_RUN_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*\Z")


def check_run_id(key: str, run_id: str) -> None:
    """Raise a one-line :class:`JaxcathError` unless ``run_id`` is a plain, portable folder name:
    letters, digits and ``. _ + -``, not starting with ``.`` or ``-``, at most 128 characters.
    Empty means a generated id."""
    if not run_id:
        return
    if len(run_id) > RUN_ID_MAX:
        raise JaxcathError(f"{key} is {len(run_id)} characters long; use at most {RUN_ID_MAX}")
    if not _RUN_ID_RE.match(run_id):
        raise JaxcathError(
            f"{key} must be a plain folder name (letters, digits and . _ + -, starting with a "
            f"letter or digit), got {run_id!r}"
        )


def seed_point(key: str, value: str) -> tuple[float, float, float] | None:
    """Parse an ``"x,y,z"`` seed point (mm); empty is ``None``."""
    if not value.strip():
        return None
    parts = value.replace(" ", ",").split(",")
    try:
        xyz = tuple(float(p) for p in parts if p)
    except ValueError:
        xyz = ()
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
        raise JaxcathError(f"{key} must be three numbers 'x,y,z' in mm, got {value!r}")
    return xyz


@dataclass(frozen=True)
class FitConfig:
    """The batched fit of eq. (4) under (5)-(9).

    A projected Levenberg-Marquardt inner solver (``iterations`` steps) inside
    ``outer_iterations`` augmented-Lagrangian rounds for constraint (6), penalty ``rho``;
    ``neighbour_passes`` extra rounds restart every problem from its neighbouring positions'
    solutions, with ``neighbour_iterations`` LM steps in each of ``neighbour_rounds``
    augmented-Lagrangian rounds (they start close). ``starts`` names the geometric initial
    guesses of the first pass (comma-separated, from ``shape``, ``shape-extended``, ``chord``).
    ``chunk_size`` lanes (problem x start) are solved per compiled call, by ``workers`` host
    threads (0: two per core, at most 16; results do not depend on it).
    ``distance`` is the point-to-curve distance the solver minimises: ``segment`` (to the
    polyline) or ``point`` (to its vertices, eq. (3) as written); with ``segment``,
    ``polish_iterations`` final LM steps minimise eq. (4) point-to-point as written.
    The passes keep each problem's best start; the finish then continues only that solution:
    the polish (or, without one, ``iterations`` more steps in one round, eq. (6)'s multiplier
    resumed), and up to ``finish_passes`` more times, with twice the steps each time, for the
    problems that have not converged yet (early exit with the work compacted: a chunk holds
    only unconverged problems).
    ``size_classes``: the solver compiles one program per class of catheter length, each
    padded only to its longest member (0: 3 classes when the design space, times the patients
    of a cohort, holds 1,000 configurations or more, else 1; the classes depend on the design
    space, never on the subset a sweep holds).
    """

    iterations: int = 2
    outer_iterations: int = 2
    neighbour_passes: int = 1
    neighbour_iterations: int = 1
    neighbour_rounds: int = 2
    starts: str = "shape,chord"
    chunk_size: int = 128
    workers: int = 0
    dtype: Literal["float32", "float64"] = "float32"
    distance: Literal["segment", "point"] = "segment"
    polish_iterations: int = 2
    finish_passes: int = 4
    rho: float = 10.0
    damping: float = 1e-3
    ftol: float = 1e-4
    constraint_tol: float = 1e-3
    size_classes: int = 0

    @property
    def array_dtype(self) -> np.dtype:
        """``dtype`` resolved once: the numpy dtype of the fit's arrays (jnp accepts it)."""
        return np.dtype(self.dtype)

    @property
    def needs_x64(self) -> bool:
        """Whether the fit's dtype needs JAX's 64-bit mode."""
        return self.array_dtype == np.float64

    @property
    def start_kinds(self) -> tuple[str, ...]:
        """``starts`` parsed: the geometric initial guesses of the first pass, in order."""
        return tuple(k.strip() for k in self.starts.split(",") if k.strip())

    @property
    def lanes_per_problem(self) -> int:
        """Solver lanes per problem before the finish's compacted re-runs: the geometric starts,
        two per neighbour pass, one finish."""
        return len(self.start_kinds) + 2 * self.neighbour_passes + 1

    def _check(self, key: str) -> None:
        for name in ("iterations", "outer_iterations", "neighbour_iterations", "neighbour_rounds"):
            _int_range(f"{key}.{name}", getattr(self, name), 1, 1000)
        _int_range(f"{key}.polish_iterations", self.polish_iterations, 0, 1000)
        _int_range(f"{key}.finish_passes", self.finish_passes, 0, 10)
        _int_range(f"{key}.neighbour_passes", self.neighbour_passes, 0, 20)
        _int_range(f"{key}.chunk_size", self.chunk_size, 1, 65536)
        _int_range(f"{key}.workers", self.workers, 0, 256)
        _int_range(f"{key}.size_classes", self.size_classes, 0, 8)
        kinds = self.start_kinds
        valid = ("shape", "shape-extended", "chord")
        bad = [k for k in kinds if k not in valid]
        if not kinds or bad or len(set(kinds)) != len(kinds):
            raise JaxcathError(
                f"{key}.starts must be a comma-separated list of distinct names from "
                f"{', '.join(valid)}; got {self.starts!r}"
            )
        for name in ("rho", "damping", "ftol", "constraint_tol"):
            _positive(f"{key}.{name}", getattr(self, name))


@dataclass(frozen=True)
class PenetrationConfig:
    """Eq. (10): ``chunk_vertices`` catheter-mesh vertices are tested per host call.

    ``distance`` is what an outside vertex's distance is measured to: ``vertex``, the nearest
    aorta-mesh vertex (eq. 10 as written, the default), or ``surface``, the nearest point of the
    wall's triangles (the more precise collision measure the paper leaves to future work; it is
    continuous as a vertex crosses the wall, where ``vertex`` jumps by about half an edge).
    """

    chunk_vertices: int = 2_000_000
    distance: Literal["vertex", "surface"] = "vertex"

    def _check(self, key: str) -> None:
        _int_range(f"{key}.chunk_vertices", self.chunk_vertices, 1000, 100_000_000)


@dataclass(frozen=True)
class ScoreConfig:
    """Eq. (11) weights. Weights that do not sum to 1 are used as the paper writes eq. (11),
    not normalised (the ranking is the same, the scores run from 0 to alpha + beta); the run
    prints :attr:`note` and records it (``manifest.json``'s ``score``, ``report.html``)."""

    alpha: float = 0.7
    beta: float = 0.3

    @property
    def note(self) -> str:
        """One line when alpha + beta != 1, else empty."""
        total = self.alpha + self.beta
        if abs(total - 1.0) <= 1e-9:
            return ""
        return (
            f"score.alpha + score.beta = {total:g}, not 1: eq. (11) is used as written, not normalised, so "
            f"the scores run from 0 to {total:g} (the ranking is that of alpha={self.alpha / total:.3g}, "
            f"beta={self.beta / total:.3g})"
        )

    def record(self) -> dict:
        """The weights, their sum and :attr:`note` (when there is one), for a run's manifest."""
        out = {"alpha": self.alpha, "beta": self.beta, "sum": round(self.alpha + self.beta, 12)}
        return {**out, "note": self.note} if self.note else out

    def _check(self, key: str) -> None:
        _nonnegative(f"{key}.alpha", self.alpha)
        _nonnegative(f"{key}.beta", self.beta)
        if self.alpha + self.beta <= 0:
            raise JaxcathError(f"{key}.alpha + {key}.beta must be > 0")


@dataclass(frozen=True)
class OutputConfig:
    """Where run folders go; ``run_id`` empty means a timestamp; ``top`` configurations are
    shown in the profile figure. A sweep is solved and written in blocks of ``block_configs``
    configurations (the unit of streaming and of resuming); ``trajectories``: also write
    ``trajectories.npz`` with every catheter's points (``auto``: when the sweep has at most
    50,000 problems; ``yes``; ``no``)."""

    root: str = "outputs"
    run_id: str = ""
    figures: bool = True
    top: int = 5
    progress: bool = True
    block_configs: int = 64
    trajectories: Literal["auto", "yes", "no"] = "auto"

    def _check(self, key: str) -> None:
        _int_range(f"{key}.top", self.top, 1, 1000)
        _int_range(f"{key}.block_configs", self.block_configs, 1, 100_000)
        if not self.root.strip():
            raise JaxcathError(f"{key}.root is empty; name the folder run folders go in (default 'outputs')")
        if "\0" in self.root or any(ord(ch) < 32 for ch in self.root):
            raise JaxcathError(f"{key}.root contains control characters: {self.root!r}")
        check_run_id(f"{key}.run_id", self.run_id)


@dataclass(frozen=True)
class LimitsConfig:
    """What a study may use. ``memory_gib``: the estimated peak memory a sweep or cohort may
    need before it is refused (GiB; 0 = 90% of this machine's memory)."""

    memory_gib: float = 0.0

    def _check(self, key: str) -> None:
        _nonnegative(f"{key}.memory_gib", self.memory_gib)


@dataclass(frozen=True)
class CohortConfig:
    """``jaxcath cohort``: every patient's anatomy is loaded (units, repair, centre line) before
    any is solved. ``on_error``: ``skip`` leaves a patient that cannot be loaded out (empty
    scores and the reason in ``cohort.json``, exit status 3) and solves the others; ``stop``
    ends the cohort there, on one line naming the patient's file and the reason (exit status 2),
    before anything is solved."""

    on_error: Literal["skip", "stop"] = "skip"

    def _check(self, key: str) -> None:
        pass


@dataclass(frozen=True)
class SensitivityConfig:
    """``jaxcath sensitivity``: gradients of d_p, theta and eq. (11)'s score with respect to
    the design and anatomy parameters, by implicit differentiation through the fit.

    ``top`` configurations (by score) are drawn in the tornado chart.
    """

    top: int = 8

    def _check(self, key: str) -> None:
        _int_range(f"{key}.top", self.top, 1, 100)


@dataclass(frozen=True)
class OptimizeConfig:
    """``jaxcath optimize``: actuator lengths optimised continuously per topology.

    ``steps`` projected Adam steps (optax) of ``learning_rate`` mm scale from ``starts`` starts
    per topology; every step re-solves the fit and differentiates through it (implicit
    differentiation). While optimising, the penetration is the smooth
    surrogate ``softplus(sharpness * sdf)^2 / sharpness^2`` and theta a smooth maximum
    (``smooth_max``, the LogSumExp temperature in units of theta) and the catheter mesh is
    the coarser ``mesh_resolution_mm`` (the re-evaluation is ``jaxcath sweep``'s, with
    ``design.mesh_resolution_mm`` and the configured fit).
    With several patients, ``aggregate`` is ``worst`` (a smooth maximum over patients) or ``mean``.
    """

    steps: int = 30
    learning_rate: float = 2.0
    starts: int = 3
    sharpness: float = 4.0
    smooth_max: float = 0.02
    mesh_resolution_mm: float = 2.2
    aggregate: Literal["worst", "mean"] = "worst"

    def _check(self, key: str) -> None:
        _int_range(f"{key}.steps", self.steps, 1, 10_000)
        _int_range(f"{key}.starts", self.starts, 1, 64)
        for name in ("learning_rate", "sharpness", "smooth_max"):
            _positive(f"{key}.{name}", getattr(self, name))
        _in_range(f"{key}.mesh_resolution_mm", self.mesh_resolution_mm, 0.2, 10.0)


@dataclass(frozen=True)
class SweepConfig:
    """Everything a sweep needs; mirrors the tables of ``configs/default.toml``."""

    components: ComponentsConfig = field(default_factory=ComponentsConfig)
    design: DesignConfig = field(default_factory=DesignConfig)
    aorta: AortaConfig = field(default_factory=AortaConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    penetration: PenetrationConfig = field(default_factory=PenetrationConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    cohort: CohortConfig = field(default_factory=CohortConfig)
    sensitivity: SensitivityConfig = field(default_factory=SensitivityConfig)
    optimize: OptimizeConfig = field(default_factory=OptimizeConfig)

    def _check(self, key: str = "") -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name)._check(f.name)


# ----------------------------------------------------------------------------- checks


def _positive(key: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise JaxcathError(f"{key} must be a finite number > 0, got {value}")


def _nonnegative(key: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise JaxcathError(f"{key} must be a finite number >= 0, got {value}")


def _in_range(key: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        lo = f"> {low:g}" if low_open else f">= {low:g}"
        raise JaxcathError(f"{key} must be {lo} and <= {high:g}, got {value}")


def _int_range(key: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise JaxcathError(f"{key} must be an integer from {low} to {high}, got {value}")
