"""Catheter configurations: enumeration (the paper's families) and static, padded topology.

A configuration is a chain of parts from the proximal end to the tip. Rigid components are
straight parts; each McKibben actuator is a constant-curvature arc enclosed by one spacer on
each side. The padded :class:`DesignBatch` holds the topology of a whole sweep in numpy (it is
fixed per compiled program); the solver gathers rows of it per problem.
"""

from __future__ import annotations

import difflib
import itertools
import math
import re
from dataclasses import dataclass

import numpy as np

from ..config import ComponentsConfig, DesignConfig
from ..errors import JaxcathError

#: Part kinds, as integers in :attr:`DesignBatch.part_kind`.
KINDS = ("force", "ivus", "valve", "spacer", "actuator")
KIND_INDEX = {k: i for i, k in enumerate(KINDS)}


@dataclass(frozen=True)
class Part:
    """One part of the chain: ``kind`` in :data:`KINDS`, ``length_mm``, ``diameter_mm``."""

    kind: str
    length_mm: float
    diameter_mm: float

    @property
    def is_arc(self) -> bool:
        return self.kind == "actuator"


@dataclass(frozen=True)
class Configuration:
    """A catheter configuration.

    Attributes
    ----------
    name : str
        As in the paper's Fig. 4: letters from the proximal end to the tip (m actuator, v valve,
        i IVUS, f force) then the actuator lengths in mm, proximal to distal (``mvmif-40-10``).
    family : int
        1 for force-IVUS-valve-n actuators, 2 for force-IVUS-m actuators-valve-p actuators.
    parts : tuple of Part
        Proximal end first.
    """

    name: str
    family: int
    parts: tuple[Part, ...]

    @property
    def actuator_lengths_mm(self) -> tuple[float, ...]:
        return tuple(p.length_mm for p in self.parts if p.is_arc)

    @property
    def length_mm(self) -> float:
        return float(sum(p.length_mm for p in self.parts))

    @property
    def distal_length_mm(self) -> float:
        """Length from the valve's distal edge to the tip (the intrusion into the heart)."""
        kinds = [p.kind for p in self.parts]
        v = kinds.index("valve")
        return float(sum(p.length_mm for p in self.parts[v + 1 :]))

    @property
    def lengths_label(self) -> str:
        return "-".join(_fmt_mm(x) for x in self.actuator_lengths_mm)


def _fmt_mm(x: float) -> str:
    return str(int(round(x))) if abs(x - round(x)) < 1e-9 else f"{x:g}"


def _actuator_block(lengths: tuple[float, ...], comps: ComponentsConfig) -> list[Part]:
    sp = comps.spacer
    out: list[Part] = []
    for length in lengths:
        out += [
            Part("spacer", sp.length_mm, sp.diameter_mm),
            Part("actuator", float(length), comps.actuator_diameter_mm),
            Part("spacer", sp.length_mm, sp.diameter_mm),
        ]
    return out


def make_configuration(
    family: int, proximal: tuple[float, ...], distal: tuple[float, ...], comps: ComponentsConfig
) -> Configuration:
    """Build one configuration.

    Parameters
    ----------
    family : int
        1 or 2.
    proximal, distal : tuple of float, mm
        Actuator lengths proximal and distal to the valve, each proximal to distal. Family 1
        has no distal actuators.
    """
    if family == 1 and distal:
        raise ValueError("family 1 has no actuators distal to the valve")
    if family == 2 and not distal:
        raise ValueError("family 2 needs at least one actuator distal to the valve")
    c = comps
    parts = (
        _actuator_block(proximal, c)
        + [Part("valve", c.valve.length_mm, c.valve.diameter_mm)]
        + _actuator_block(distal, c)
        + [Part("ivus", c.ivus.length_mm, c.ivus.diameter_mm), Part("force", c.force.length_mm, c.force.diameter_mm)]
    )
    letters = "m" * len(proximal) + "v" + "m" * len(distal) + "if"
    lengths = "-".join(_fmt_mm(x) for x in proximal + distal)
    return Configuration(f"{letters}-{lengths}", family, tuple(parts))


def grid_steps(design: DesignConfig) -> int:
    """Steps of the actuator length grid: lengths ``length_min_mm + k * length_step_mm`` for
    ``k = 0 .. grid_steps`` (the last one at most ``length_max_mm``)."""
    return int(math.floor((design.length_max_mm - design.length_min_mm) / design.length_step_mm + 1e-9))


def enumerate_configurations(comps: ComponentsConfig, design: DesignConfig) -> list[Configuration]:
    """All configurations allowed by ``design`` (the paper's 110 with the defaults).

    Family 1 is force-IVUS-valve-n actuators; family 2 is force-IVUS-m actuators-valve-p
    actuators with m >= 1; ``min_actuators <= m + p <= max_actuators``; every ordered choice of
    lengths from the length grid; the part distal to the valve strictly shorter than
    ``intrusion_limit_mm``. ``design.only`` lists names instead, each checked against these
    rules (:func:`configuration_from_name`).
    """
    if design.only.strip():
        # built from the names, not filtered from the whole space: a fine length step can
        # allow millions of configurations
        wanted = [w.strip() for w in design.only.split(",") if w.strip()]
        out = [configuration_from_name(w, comps, design) for w in wanted]
        return list({c.name: c for c in out}.values())
    grid = [design.length_min_mm + i * design.length_step_mm for i in range(grid_steps(design) + 1)]
    out: list[Configuration] = []
    for n in range(design.min_actuators, design.max_actuators + 1):
        for lengths in itertools.product(grid, repeat=n):
            out.append(make_configuration(1, tuple(lengths), (), comps))
        for m in range(1, n + 1):
            for lengths in itertools.product(grid, repeat=n):
                cfg = make_configuration(2, tuple(lengths[: n - m]), tuple(lengths[n - m :]), comps)
                if cfg.distal_length_mm < design.intrusion_limit_mm - 1e-9:
                    out.append(cfg)
    out = [c for c in out if c.distal_length_mm < design.intrusion_limit_mm - 1e-9]
    if not out:
        raise JaxcathError(
            "design: these settings allow no configuration; relax design.intrusion_limit_mm "
            "or the actuator length range"
        )
    return out


_NAME_RE = re.compile(r"(m*)v(m*)if-([0-9.]+(?:-[0-9.]+)*)\Z")


def configuration_from_name(name: str, comps: ComponentsConfig, design: DesignConfig) -> Configuration:
    """The configuration called ``name`` (``mvmif-20-10``, or off the grid ``mvmif-23.4-11.2``),
    checked against the design space of ``design`` (actuator count, length range, intrusion
    rule); a one-line
    :class:`JaxcathError` naming ``design.only`` otherwise."""
    m = _NAME_RE.match(name)
    lengths: list[float] = []
    if m:
        try:
            lengths = [float(x) for x in m.group(3).split("-")]
        except ValueError:
            m = None
    if not m or len(lengths) != len(m.group(1)) + len(m.group(2)) or not m.group(1) + m.group(2):
        raise JaxcathError(
            f"design.only: no configuration named '{name}' (a name is the letters m, v, i, f from "
            "the proximal end, then the actuator lengths in mm, e.g. mvmif-20-10)"
        )
    p, d = len(m.group(1)), len(m.group(2))
    n = p + d
    if not design.min_actuators <= n <= design.max_actuators:
        raise JaxcathError(
            f"design.only: '{name}' has {n} actuators; the design allows "
            f"{design.min_actuators}-{design.max_actuators} (design.min_actuators/max_actuators)"
        )
    lo, hi, step = design.length_min_mm, design.length_max_mm, design.length_step_mm
    n_steps = grid_steps(design)
    limit = design.intrusion_limit_mm - 1e-9

    def hint() -> str:  # the closest valid names that change one length
        ks = [min(max(round((L - lo) / step), 0), n_steps) for L in lengths]
        cands = set()
        for i in range(n):
            for k in range(max(0, ks[i] - 500), min(n_steps, ks[i] + 500) + 1):
                trial = [lo + kk * step for kk in ks]
                trial[i] = lo + k * step
                c = make_configuration(2 if d else 1, tuple(trial[:p]), tuple(trial[p:]), comps)
                if c.distal_length_mm < limit:
                    cands.add(c.name)
        match = difflib.get_close_matches(name, sorted(cands), n=1, cutoff=0.5)
        return f" (did you mean '{match[0]}'?)" if match else ""

    for L in lengths:
        # off-grid lengths are allowed (a continuous design, ``jaxcath optimize``'s
        # mvmif-23.4-11.2); the grid only says what a whole sweep enumerates
        if not lo - 1e-9 <= L <= hi + 1e-9:
            raise JaxcathError(
                f"design.only: no configuration named '{name}': {_fmt_mm(L)} mm is outside the "
                f"actuator lengths {_fmt_mm(lo)}..{_fmt_mm(hi)} mm (design.length_min_mm/"
                f"length_max_mm){hint()}"
            )
    grid = [
        lo + round((L - lo) / step) * step if abs((L - lo) / step - round((L - lo) / step)) < 1e-6 else L
        for L in lengths
    ]
    cfg = make_configuration(2 if d else 1, tuple(grid[:p]), tuple(grid[p:]), comps)
    if cfg.distal_length_mm >= limit:
        raise JaxcathError(
            f"design.only: no configuration named '{name}': it reaches {cfg.distal_length_mm:g} mm "
            f"past the valve, and design.intrusion_limit_mm allows less than "
            f"{design.intrusion_limit_mm:g}{hint()}"
        )
    return cfg


@dataclass(frozen=True)
class DesignBatch:
    """Static, padded topology of C configurations (numpy; fixed per compiled program).

    Attributes
    ----------
    names : (C,) str
    family : (C,) int
    part_kind : (C, NP) int
        Index into :data:`KINDS`; padding parts are zero-length spacers.
    part_length : (C, NP) float, mm
    part_radius : (C, NP) float, mm
    part_actuator : (C, NP) int
        Actuator slot (0..K-1, proximal to distal) of an arc part, -1 for straight parts.
    part_mask : (C, NP) bool
    actuator_length : (C, K) float, mm
        Zero for padding slots.
    actuator_mask : (C, K) bool
    kappa_max : (C, K) float, 1/mm
        ``1 / R_min`` with ``R_min = (L + delta) / (2 pi)`` (eq. 8); zero for padding slots.
    actuator_start : (C, K) float, mm
        Arc length of each actuator's proximal end from the catheter's proximal end.
    sample_part : (C, P) int
        Part of each centre-line sample; samples are about ``point_spacing_mm`` apart, the
        proximal end first; padding repeats the tip.
    sample_s : (C, P) float, mm
        Arc length of each sample within its part.
    sample_mask : (C, P) bool
    length : (C,) float, mm
        Catheter length.
    """

    names: np.ndarray
    family: np.ndarray
    part_kind: np.ndarray
    part_length: np.ndarray
    part_radius: np.ndarray
    part_actuator: np.ndarray
    part_mask: np.ndarray
    actuator_length: np.ndarray
    actuator_mask: np.ndarray
    kappa_max: np.ndarray
    actuator_start: np.ndarray
    sample_part: np.ndarray
    sample_s: np.ndarray
    sample_mask: np.ndarray
    length: np.ndarray
    configurations: tuple[Configuration, ...]

    @property
    def n_configs(self) -> int:
        return len(self.names)

    @property
    def n_actuators(self) -> int:
        return self.actuator_length.shape[1]


def pack_designs(
    configs: list[Configuration],
    design: DesignConfig,
    n_parts: int | None = None,
    n_actuators: int | None = None,
    n_points: int | None = None,
) -> DesignBatch:
    """Pad configurations into a :class:`DesignBatch`.

    The pad sizes default to the batch's maxima; pass them to share one compiled program
    between batches (e.g. ``n_parts = 3 * max_actuators + 3``).
    """
    C = len(configs)
    NP = n_parts or max(len(c.parts) for c in configs)
    K = n_actuators if n_actuators is not None else max(1, max(len(c.actuator_lengths_mm) for c in configs))
    K = max(K, 1)
    samples = []
    for c in configs:
        sp, ss = [0], [0.0]
        for i, p in enumerate(c.parts):
            n = max(1, int(math.ceil(p.length_mm / design.point_spacing_mm - 1e-9)))
            sp += [i] * n
            ss += [p.length_mm * (k + 1) / n for k in range(n)]
        samples.append((sp, ss))
    P = n_points or max(len(s[0]) for s in samples)
    if NP < max(len(c.parts) for c in configs) or P < max(len(s[0]) for s in samples):
        raise ValueError("pad sizes smaller than the batch")
    part_kind = np.full((C, NP), KIND_INDEX["spacer"], np.int32)
    part_length = np.zeros((C, NP))
    part_radius = np.zeros((C, NP))
    part_actuator = np.full((C, NP), -1, np.int32)
    part_mask = np.zeros((C, NP), bool)
    act_len = np.zeros((C, K))
    act_mask = np.zeros((C, K), bool)
    act_start = np.zeros((C, K))
    sample_part = np.zeros((C, P), np.int32)
    sample_s = np.zeros((C, P))
    sample_mask = np.zeros((C, P), bool)
    for ci, c in enumerate(configs):
        k = 0
        s0 = 0.0
        for i, p in enumerate(c.parts):
            part_kind[ci, i] = KIND_INDEX[p.kind]
            part_length[ci, i] = p.length_mm
            part_radius[ci, i] = p.diameter_mm / 2
            part_mask[ci, i] = True
            if p.is_arc:
                if k >= K:
                    raise ValueError("n_actuators smaller than the batch")
                part_actuator[ci, i] = k
                act_len[ci, k] = p.length_mm
                act_mask[ci, k] = True
                act_start[ci, k] = s0
                k += 1
            s0 += p.length_mm
        sp, ss = samples[ci]
        n = len(sp)
        sample_part[ci, :n] = sp
        sample_s[ci, :n] = ss
        sample_mask[ci, :n] = True
        sample_part[ci, n:] = sp[-1]
        sample_s[ci, n:] = ss[-1]
    kappa_max = np.where(act_mask, 2 * np.pi / (act_len + design.delta_mm), 0.0)
    return DesignBatch(
        names=np.array([c.name for c in configs]),
        family=np.array([c.family for c in configs], np.int32),
        part_kind=part_kind,
        part_length=part_length,
        part_radius=part_radius,
        part_actuator=part_actuator,
        part_mask=part_mask,
        actuator_length=act_len,
        actuator_mask=act_mask,
        kappa_max=kappa_max,
        actuator_start=act_start,
        sample_part=sample_part,
        sample_s=sample_s,
        sample_mask=sample_mask,
        length=np.array([c.length_mm for c in configs]),
        configurations=tuple(configs),
    )
