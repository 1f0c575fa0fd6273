"""``jaxcath export``: a catheter mesh at one position of a run folder (PLY, STL, VTP or GLB)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import JaxcathError
from ..output.export import export_mesh

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    ex = sub.add_parser("export", help="write a catheter mesh at one position of a run (PLY, STL, VTP or GLB)")
    ex.add_argument("run", help="run folder (outputs/<run-id>)")
    ex.add_argument("--name", dest="config_name", help="configuration name, e.g. mvmif-40-10 (as in scores.csv)")
    ex.add_argument("--config", dest="config_name", help=argparse.SUPPRESS)  # deprecated alias of --name
    ex.add_argument("--position", type=int, required=True, help="aorta centre-line point index j")
    ex.add_argument("-o", "--output", required=True, help="output file (.ply, .stl, .vtp or .glb)")
    ex.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.config_name is None:
        raise JaxcathError("--name: name the configuration to export (as in scores.csv), e.g. --name mvmif-40-10")
    out = export_mesh(Path(args.run), args.config_name, args.position, Path(args.output))
    print(f"wrote {out}")
    return 0
