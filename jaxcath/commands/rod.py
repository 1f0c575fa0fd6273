"""``jaxcath rod``: one elastic rod's static equilibrium from a case file, as a CSV of its nodes
(docs/mechanics.md: the model, the case file, the validation)."""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import JaxcathError
from ..mechanics import ROD_STATUS_NAMES, NewtonOptions, RodStatus, load_case, load_steps, node_arc_length, solve_rods
from ..runtime import atomic_path
from .common import EXIT_UNTRUSTED

__all__ = ["add_parser", "run", "HEADER"]

#: The CSV's columns: arc length from the base (the ghost node behind the clamp at -l/2), the
#: node's position, and the wall's force on it (0 until wall contact is built).
HEADER = "s_mm,x,y,z,contact_force_N"


def add_parser(sub) -> None:
    p = sub.add_parser(
        "rod",
        help="one elastic rod's static equilibrium (clamped base, dead tip loads) from a case file",
        description="Solve one discrete elastic rod's static equilibrium (Newton, load continuation, float64) "
        "from a TOML case file ([rod] length_mm, EI_Nmm2, nodes; optional radius_mm, GJ_Nmm2, "
        "rest_curvature_per_mm; [base] position_mm, tangent, normal; [load] tip_force_N, tip_moment_Nmm). "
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
    fractions = load_steps(params)
    lanes = jax.tree_util.tree_map(lambda a: a[None], params)
    sol = solve_rods(shape, lanes, NewtonOptions(), jnp.asarray(fractions))
    x = np.asarray(sol.x[0])
    s = np.asarray(node_arc_length(params.rest_length))
    status = int(sol.status[0])
    table = np.column_stack([s, x, np.zeros(shape.nodes)])
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(out) as tmp:
            np.savetxt(tmp, table, delimiter=",", header=HEADER, comments="", fmt="%.9g")
    except OSError as exc:
        raise JaxcathError(f"-o {out}: cannot write: {exc.strerror}") from None
    tip = ", ".join(f"{v:.4f}" for v in x[-1])
    print(
        f"rod: {ROD_STATUS_NAMES[status]}, {int(sol.iterations[0])} Newton iterations in {len(fractions)} load "
        f"steps; tip ({tip}) mm; energy {float(sol.energy[0]):.6g} N mm"
    )
    print(f"wrote {out}: {shape.nodes} nodes")
    return 0 if status == RodStatus.CONVERGED else EXIT_UNTRUSTED
