"""The ``jaxcath rod`` case file: one rod, its clamp and its loads, as TOML (mm, N, N mm^2).

::

    [rod]
    length_mm = 100.0
    EI_Nmm2 = 100.0            # bending stiffness E I
    nodes = 51                 # N + 1 nodes, >= 3
    radius_mm = 0.5            # optional (wall contact, part 2)
    GJ_Nmm2 = 76.9             # optional; default EI / (1 + nu), nu = 0.3
    rest_curvature_per_mm = [0.0, 0.0]   # optional (k_n, k_b)

    [base]                     # optional; these are the defaults
    position_mm = [0.0, 0.0, 0.0]
    tangent = [1.0, 0.0, 0.0]
    normal = [0.0, 1.0, 0.0]

    [load]                     # optional; dead loads at the free end
    tip_force_N = [0.0, -1.0, 0.0]
    tip_moment_Nmm = [0.0, 0.0, 0.0]

    [wall]                     # optional: the rod stays inside this closed vessel surface
    mesh = "vessel.stl"        # relative to the case file; STL, OBJ, PLY, OFF, GLB, VTP, VTK
    units = "auto"             # optional: auto (mm or m from the size), mm, cm, m, in
    spacing_mm = 0.5           # optional: the signed-distance grid's voxel
    insertion_steps = 10       # optional: the rod is pushed in from the base in this many steps

With a wall the rod is pushed in from the base (its length grows in ``insertion_steps`` equal
steps, each equilibrium from the previous one, docs/mechanics.md) and each node's wall force
is the contact law's multiplier; the base must lie inside the vessel.

Every problem is one :class:`~jaxcath.errors.JaxcathError` line naming the file and the key:
an unknown table or key (with the nearest valid name), a wrong type, a non-finite number, a
value out of range, a tangent and normal that are parallel.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import JaxcathError
from ..meshes.io import UNIT_MM
from .rod import RodParams, RodShape, uniform_rod

__all__ = ["RodCase", "load_case", "CASE_KEYS", "POISSON", "MAX_NODES"]

#: Poisson's ratio of the default ``GJ = EI / (1 + nu)`` (an isotropic circular section).
POISSON = 0.3
#: The most nodes a case may ask for (a larger rod is one long compile for no accuracy: the
#: elastica's error is 1e-4 L at 51 nodes, docs/mechanics.md).
MAX_NODES = 4001

#: Table -> its keys.
CASE_KEYS = {
    "rod": ("length_mm", "EI_Nmm2", "nodes", "radius_mm", "GJ_Nmm2", "rest_curvature_per_mm"),
    "base": ("position_mm", "tangent", "normal"),
    "load": ("tip_force_N", "tip_moment_Nmm"),
    "wall": ("mesh", "units", "spacing_mm", "insertion_steps"),
}
_REQUIRED = ("length_mm", "EI_Nmm2", "nodes")
#: ``wall.units``: auto (mm or m, decided from the mesh's size) or a unit.
UNITS = ("auto", *UNIT_MM)


@dataclass(frozen=True)
class RodCase:
    """One rod's case, checked (floats and tuples; mm, N, N mm^2)."""

    length_mm: float
    EI_Nmm2: float
    nodes: int
    radius_mm: float = 0.5
    GJ_Nmm2: float | None = None
    rest_curvature_per_mm: tuple[float, ...] = (0.0, 0.0)
    position_mm: tuple[float, ...] = (0.0, 0.0, 0.0)
    tangent: tuple[float, ...] = (1.0, 0.0, 0.0)
    normal: tuple[float, ...] = (0.0, 1.0, 0.0)
    tip_force_N: tuple[float, ...] = (0.0, 0.0, 0.0)
    tip_moment_Nmm: tuple[float, ...] = (0.0, 0.0, 0.0)
    wall_mesh: str | None = None
    wall_units: str = "auto"
    wall_spacing_mm: float = 0.5
    insertion_steps: int = 10

    @property
    def GJ(self) -> float:
        """The torsional stiffness, N mm^2 (default ``EI / (1 + nu)``)."""
        return self.EI_Nmm2 / (1.0 + POISSON) if self.GJ_Nmm2 is None else self.GJ_Nmm2

    def rod(self, dtype) -> tuple[RodShape, RodParams]:
        """The rod's static shape and traced parameters (:func:`~jaxcath.mechanics.rod.uniform_rod`)."""
        return uniform_rod(
            self.nodes,
            self.length_mm,
            self.EI_Nmm2,
            GJ=self.GJ,
            radius_mm=self.radius_mm,
            rest_curvature=self.rest_curvature_per_mm,
            base_position=self.position_mm,
            base_tangent=self.tangent,
            base_normal=self.normal,
            tip_force=self.tip_force_N,
            tip_moment=self.tip_moment_Nmm,
            dtype=dtype,
        )


def _nearest(name: str, options, table: bool = False) -> str:
    match = difflib.get_close_matches(name, list(options), n=1, cutoff=0.4)
    if not match:
        return ""
    return f" (did you mean '[{match[0]}]'?)" if table else f" (did you mean '{match[0]}'?)"


def _number(key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise JaxcathError(f"{key} expects a number, got {value!r:.40}")
    out = float(value)
    if not math.isfinite(out):
        raise JaxcathError(f"{key} must be finite, got {value!r}")
    return out


def _vector(key: str, value: object, n: int) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise JaxcathError(f"{key} expects a list of {n} numbers, got {value!r:.60}")
    return tuple(_number(f"{key}[{i}]", v) for i, v in enumerate(value))


def _positive(key: str, value: object) -> float:
    out = _number(key, value)
    if out <= 0:
        raise JaxcathError(f"{key} must be > 0, got {out:g}")
    return out


def _direction(key: str, value: object) -> np.ndarray:
    v = np.asarray(_vector(key, value, 3))
    if np.linalg.norm(v) < 1e-12:
        raise JaxcathError(f"{key} must be a nonzero direction, got {value!r}")
    return v / np.linalg.norm(v)


def parse_case(data: dict) -> RodCase:
    """A :class:`RodCase` from a parsed TOML document (errors without the file's name)."""
    for table, body in data.items():
        owner = [t for t, keys in CASE_KEYS.items() if table in keys]
        if table not in CASE_KEYS and owner and not isinstance(body, dict):
            raise JaxcathError(f"'{table}' belongs in a table: [{owner[0]}] {table} = ...")
        if table not in CASE_KEYS:
            raise JaxcathError(f"unknown table '[{table}]'{_nearest(table, CASE_KEYS, table=True)}")
        if not isinstance(body, dict):
            raise JaxcathError(f"'{table}' is a table: write [{table}] and its keys")
        for key in body:
            if key not in CASE_KEYS[table]:
                full = [f"{table}.{k}" for t in CASE_KEYS for k in CASE_KEYS[t] if t == table]
                raise JaxcathError(f"unknown key '{table}.{key}'{_nearest(f'{table}.{key}', full)}")
    rod, base, load = data.get("rod"), data.get("base", {}), data.get("load", {})
    wall = data.get("wall", {})
    if "wall" in data and "mesh" not in wall:
        raise JaxcathError("wall.mesh is missing (the [wall] table names the vessel's surface file)")
    mesh = wall.get("mesh")
    if mesh is not None and (not isinstance(mesh, str) or not mesh.strip()):
        raise JaxcathError(f"wall.mesh expects a file name, got {mesh!r:.40}")
    units = wall.get("units", "auto")
    if units not in UNITS:
        raise JaxcathError(f"wall.units must be one of {', '.join(UNITS)}, got {units!r:.40}")
    steps = wall.get("insertion_steps", 10)
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= 1000:
        raise JaxcathError(f"wall.insertion_steps expects an integer from 1 to 1000, got {steps!r:.40}")
    if rod is None:
        raise JaxcathError("the case has no [rod] table; it needs length_mm, EI_Nmm2 and nodes")
    for key in _REQUIRED:
        if key not in rod:
            raise JaxcathError(f"rod.{key} is missing (the [rod] table needs {', '.join(_REQUIRED)})")
    nodes = rod["nodes"]
    if isinstance(nodes, bool) or not isinstance(nodes, int):
        raise JaxcathError(f"rod.nodes expects an integer, got {nodes!r:.40}")
    if not 3 <= nodes <= MAX_NODES:
        raise JaxcathError(f"rod.nodes must be between 3 and {MAX_NODES}, got {nodes}")
    tangent = _direction("base.tangent", base.get("tangent", [1.0, 0.0, 0.0]))
    normal = _direction("base.normal", base.get("normal", [0.0, 1.0, 0.0]))
    if np.linalg.norm(np.cross(tangent, normal)) < 1e-6:
        raise JaxcathError("base.normal must not be parallel to base.tangent (it fixes the rod's twist at the clamp)")
    return RodCase(
        length_mm=_positive("rod.length_mm", rod["length_mm"]),
        EI_Nmm2=_positive("rod.EI_Nmm2", rod["EI_Nmm2"]),
        nodes=nodes,
        radius_mm=_positive("rod.radius_mm", rod.get("radius_mm", 0.5)),
        GJ_Nmm2=_positive("rod.GJ_Nmm2", rod["GJ_Nmm2"]) if "GJ_Nmm2" in rod else None,
        rest_curvature_per_mm=_vector("rod.rest_curvature_per_mm", rod.get("rest_curvature_per_mm", [0.0, 0.0]), 2),
        position_mm=_vector("base.position_mm", base.get("position_mm", [0.0, 0.0, 0.0]), 3),
        tangent=tuple(float(v) for v in tangent),
        normal=tuple(float(v) for v in normal),
        tip_force_N=_vector("load.tip_force_N", load.get("tip_force_N", [0.0, 0.0, 0.0]), 3),
        tip_moment_Nmm=_vector("load.tip_moment_Nmm", load.get("tip_moment_Nmm", [0.0, 0.0, 0.0]), 3),
        wall_mesh=mesh,
        wall_units=units,
        wall_spacing_mm=_positive("wall.spacing_mm", wall.get("spacing_mm", 0.5)),
        insertion_steps=steps,
    )


def load_case(path: str | Path) -> RodCase:
    """Read and check a case file; every problem is one line naming the file."""
    path = Path(path)
    if not path.is_file():
        raise JaxcathError(f"case file '{path}' not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError) as exc:
        raise JaxcathError(f"case file '{path}' is not valid TOML: {exc}") from None
    try:
        case = parse_case(data)
    except JaxcathError as exc:
        raise JaxcathError(f"{path}: {exc}") from None
    mesh = case.wall_mesh
    if mesh is not None and not mesh.startswith("synthaorta:"):
        # a mesh beside the case file, wherever the command runs (~ expanded; absolute kept)
        mesh = Path(mesh).expanduser()
        case = replace(case, wall_mesh=str(mesh if mesh.is_absolute() else path.parent / mesh))
    return case
