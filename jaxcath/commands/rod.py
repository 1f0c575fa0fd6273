"""``jaxcath rod``: one elastic rod's static equilibrium from a case file, as a CSV of its nodes
(docs/mechanics.md: the model, the case file, the validation)."""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..anatomy.load import load_surface
from ..anatomy.vessel_ends import end_faces
from ..errors import JaxcathError
from ..mechanics import ROD_STATUS_NAMES, NewtonOptions, RodStatus, load_case, load_steps, node_arc_length, solve_rods
from ..mechanics.contact import insert, wall_distance, wall_from_mesh
from ..runtime import atomic_path
from .common import EXIT_UNTRUSTED

__all__ = ["add_parser", "run", "HEADER"]

#: The CSV's columns: arc length from the base (the ghost node behind the clamp at -l/2), the
#: node's position, and the wall's force on it (N; 0 without a [wall], and off the wall).
HEADER = "s_mm,x,y,z,contact_force_N"
#: The largest signed-distance grid a [wall] may ask for (voxels; about 1.6 GB of float64
#: values and spline coefficients together).
MAX_VOXELS = 1e8


def add_parser(sub) -> None:
    p = sub.add_parser(
        "rod",
        help="one elastic rod's static equilibrium (clamped base, dead tip loads) from a case file",
        description="Solve one discrete elastic rod's static equilibrium (Newton, load continuation, float64) "
        "from a TOML case file ([rod] length_mm, EI_Nmm2, nodes; optional radius_mm, GJ_Nmm2, "
        "rest_curvature_per_mm; [base] position_mm, tangent, normal; [load] tip_force_N, tip_moment_Nmm; "
        "[wall] mesh, units, spacing_mm, insertion_steps: the rod pushed in from the base inside a closed vessel "
        "surface, with each node's wall force). "
        "Units: mm, N, N mm^2. Exit status 3: the file is written but the solve did not converge to a stable "
        "equilibrium.",
    )
    p.add_argument("case", help="case file (TOML; configs/rod_cantilever.toml is an example)")
    p.add_argument("-o", "--output", help=f"output CSV ({HEADER}); default <case>_rod.csv here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.output) if args.output else Path(f"{Path(args.case).stem}_rod.csv")
    if out.suffix.lower() != ".csv":
        raise JaxcathError(f"-o {out}: the rod is written as CSV; name a .csv file")
    if out.is_dir():
        raise JaxcathError(f"-o {out}: is a directory; name a .csv file")
    case = load_case(args.case)
    jax.config.update("jax_enable_x64", True)  # the application may set JAX's global state; the library never does
    shape, params = case.rod(jnp.float64)
    if case.wall_mesh is None:
        fractions = load_steps(params)
        lanes = jax.tree_util.tree_map(lambda a: a[None], params)
        sol = solve_rods(shape, lanes, NewtonOptions(), jnp.asarray(fractions))
        x, force = np.asarray(sol.x[0]), np.zeros(shape.nodes)
        status, its, energy = int(sol.status[0]), int(sol.iterations[0]), float(sol.energy[0])
        how = f"{its} Newton iterations in {len(fractions)} load steps"
    else:
        x, force, status, its, energy, how = _in_wall(case, shape, params)
    s = np.asarray(node_arc_length(params.rest_length))
    table = np.column_stack([s, x, force])
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(out) as tmp:
            np.savetxt(tmp, table, delimiter=",", header=HEADER, comments="", fmt="%.9g")
    except OSError as exc:
        raise JaxcathError(f"-o {out}: cannot write: {exc.strerror}") from None
    tip = ", ".join(f"{v:.4f}" for v in x[-1])
    print(f"rod: {ROD_STATUS_NAMES[status]}, {how}; tip ({tip}) mm; energy {energy:.6g} N mm")
    print(f"wrote {out}: {shape.nodes} nodes")
    return 0 if status == RodStatus.CONVERGED else EXIT_UNTRUSTED


def _in_wall(case, shape, params):
    """The rod pushed in from the base inside the case's vessel surface (float64)."""
    surf = load_surface(case.wall_mesh, case.wall_units)
    for line in surf.notes:
        print(line)
    ends = end_faces(surf.vertices, surf.faces, surf.caps)
    band = max(6.0, 4.0 * case.radius_mm)
    # the grid's size before it is built: a tiny spacing would allocate until the process dies
    extent = np.ptp(surf.vertices, axis=0) + 2 * (band + 2 * case.wall_spacing_mm)
    voxels = float(np.prod(np.ceil(extent / case.wall_spacing_mm) + 1))
    if voxels > MAX_VOXELS:
        fits = float(np.cbrt(np.prod(extent) / MAX_VOXELS))
        raise JaxcathError(
            f"wall.spacing_mm = {case.wall_spacing_mm:g} makes a grid of {voxels:.3g} voxels over {case.wall_mesh} "
            f"(at most {MAX_VOXELS:.0e}): use wall.spacing_mm >= {np.ceil(fits * 100) / 100:g}"
        )
    wall = wall_from_mesh(
        surf.vertices, surf.faces, ends, spacing_mm=case.wall_spacing_mm, band_mm=band, dtype=jnp.float64
    )
    clearance = -float(wall_distance(wall, params.base_position)) - case.radius_mm
    if clearance < 0:
        where = ", ".join(f"{v:g}" for v in case.position_mm)
        raise JaxcathError(
            f"base.position_mm ({where}) is {'outside' if clearance < -case.radius_mm else 'within radius_mm of'} "
            f"the wall of {case.wall_mesh}: put the clamp inside the vessel"
        )
    fractions = jnp.arange(1, case.insertion_steps + 1, dtype=jnp.float64) / case.insertion_steps
    sols = jax.jit(lambda p, w: insert(shape, p, w, fractions))(params, wall)
    last = jax.tree_util.tree_map(lambda a: np.asarray(a[-1]), sols)
    force = np.asarray(last.force)
    touching = int(np.sum(force > 0))
    how = (
        f"pushed in over {case.insertion_steps} steps ({int(np.sum(np.asarray(sols.iterations)))} Newton iterations, "
        f"{int(np.sum(np.asarray(sols.updates)))} multiplier updates); wall force {force.sum():.4g} N in all, "
        f"{force.max():.4g} N at most, {touching} of {shape.nodes} nodes touching"
    )
    return (
        np.asarray(last.rod.x),
        force,
        int(last.status),
        int(np.sum(np.asarray(sols.iterations))),
        float(last.rod.energy),
        how,
    )
