"""VMTK's centre line of one surface, for ``centerline_vs_vmtk.py`` (run under Python >= 3.12).

Runs in the separate VMTK environment (``benchmarks/.vmtk-venv``), so it imports nothing from
jaxcath. ``vmtkcenterlines`` with point-list seeds (``-seedselector pointlist``), the source at
the access end and the target at the valve; the line is resampled every 0.5 mm.

Usage::

    python vmtk_worker.py SURFACE.stl "sx sy sz" "tx ty tz" OUT.npz [--cap]

``--cap`` first closes the open ends with ``vmtksurfacecapper -method centerpoint`` (pointlist
seeds do not cap, and on an open surface the Voronoi diagram leaks out of the openings).

OUT.npz holds ``points`` (n, 3) mm, ordered source -> target, ``radius`` (n,) mm (VMTK's
``MaximumInscribedSphereRadius``) and ``seconds`` (capping and the centre-line computation, without
reading the file).
"""

from __future__ import annotations

import sys
import time

import numpy as np


def main(argv: list[str]) -> int:
    from vmtk import vmtkscripts

    cap = "--cap" in argv
    surface, src, tgt, out = [a for a in argv if a != "--cap"]
    reader = vmtkscripts.vmtkSurfaceReader()
    reader.InputFileName = surface
    reader.Execute()
    t0 = time.perf_counter()
    poly = reader.Surface
    if cap:
        capper = vmtkscripts.vmtkSurfaceCapper()
        capper.Surface = poly
        capper.Method = "centerpoint"
        capper.Interactive = 0
        capper.Execute()
        poly = capper.Surface
    cl = vmtkscripts.vmtkCenterlines()
    cl.Surface = poly
    cl.SeedSelectorName = "pointlist"
    cl.SourcePoints = [float(x) for x in src.split()]
    cl.TargetPoints = [float(x) for x in tgt.split()]
    cl.AppendEndPoints = 0
    cl.Resampling = 1
    cl.ResamplingStepLength = 0.5
    cl.Execute()
    seconds = time.perf_counter() - t0
    lines = cl.Centerlines
    pts = np.array([lines.GetPoint(i) for i in range(lines.GetNumberOfPoints())])
    rad_array = lines.GetPointData().GetArray("MaximumInscribedSphereRadius")
    rad = np.array([rad_array.GetValue(i) for i in range(len(pts))]) if rad_array else np.full(len(pts), np.nan)
    if len(pts) and np.linalg.norm(pts[0] - cl.SourcePoints) > np.linalg.norm(pts[-1] - cl.SourcePoints):
        pts, rad = pts[::-1], rad[::-1]  # VMTK walks back from the target: give it source first
    np.savez(out, points=pts, radius=rad, seconds=seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
