"""``jaxcath centerline``: a mesh's main-lumen centre line (access side -> valve) as a CSV file."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..anatomy.centerline import extract_centerline
from ..anatomy.load import anatomy_name, load_estimate, load_surface
from ..config import seed_point
from ..errors import JaxcathError
from ..meshes.io import UNIT_MM
from ..polyline import arc_length
from ..runtime import atomic_path

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    cl = sub.add_parser("centerline", help="extract a mesh's main-lumen centre line (access side -> valve)")
    cl.add_argument("mesh", help="mesh file (STL, OBJ, PLY, OFF, GLB, VTP, VTK) or synthaorta:PATH#N")
    cl.add_argument("--start", nargs=3, metavar=("X", "Y", "Z"), help="seed near the access end (mm)")
    cl.add_argument("--end", nargs=3, metavar=("X", "Y", "Z"), help="seed near the valve (mm)")
    cl.add_argument(
        "--units",
        choices=("auto", *UNIT_MM),
        default="auto",
        help="mesh units (default: auto, which decides between mm and m from the size)",
    )
    cl.add_argument("--spacing", type=float, default=3.97, help="point spacing in mm (default 3.97)")
    cl.add_argument("-o", "--output", help="output CSV (header x,y,z, mm); default <mesh>_centerline.csv here")
    cl.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    start = seed_point("--start", ",".join(args.start)) if args.start else None
    end = seed_point("--end", ",".join(args.end)) if args.end else None
    if (start is None) != (end is None):
        raise JaxcathError("--start and --end go together: give both seed points or neither")
    if args.spacing <= 0:
        raise JaxcathError(f"--spacing must be > 0, got {args.spacing}")
    out = Path(args.output) if args.output else Path(f"{anatomy_name(args.mesh)}_centerline.csv")
    if out.suffix.lower() != ".csv":
        raise JaxcathError(f"-o {out}: the centre line is written as CSV; name a .csv file")
    if out.is_dir():
        raise JaxcathError(f"-o {out}: is a directory; name a .csv file")
    if (line := load_estimate(args.mesh)) is not None:
        print(line)
    surf = load_surface(args.mesh, args.units)
    for line in surf.notes:
        print(line)
    res = extract_centerline(
        surf.vertices, surf.faces, start=start, end=end, spacing_mm=args.spacing, name=surf.name, caps=surf.caps
    )
    print(res.message)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(out) as tmp:
            np.savetxt(tmp, res.points, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
    except OSError as exc:
        raise JaxcathError(f"-o {out}: cannot write: {exc.strerror}") from None
    print(
        f"wrote {out}: {len(res.points)} points, {arc_length(res.points)[-1]:.1f} mm, inscribed radius "
        f"{res.radius.min():.1f}-{res.radius.max():.1f} mm"
    )
    return 0
