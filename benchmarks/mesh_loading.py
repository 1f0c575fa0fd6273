"""Benchmark: mesh pre-processing of a large STL (issue 22, finding 7), stage by stage.

Writes an aorta-like tube (a swept circle along a 400 mm curved path with an arch, radius
10 -> 14 mm, open at both ends) as a binary STL of about 0.2 M and 2 M faces under /tmp (an
unindexed triangle soup, so vertex merging is part of the cost), then times each stage that
``aorta.mesh=FILE`` runs, at both sizes side by side, with the ratio (10 is linear growth):

    .venv/bin/python benchmarks/mesh_loading.py [--faces 200000,2000000] [--noise 0.0] [--keep]

- read: ``meshes.io.read_mesh``;
- repair: ``meshes.repair.repair_mesh`` (merging, clean-up, winding, caps, the thick-wall test,
  the closed-surface check and the self-intersection test), with the units check before it;
- ends: ``anatomy.vessel_ends.candidate_ends``;
- centre line: ``anatomy.centerline.extract_centerline`` (it finds the ends again: the ends time
  is part of it);
- scene: ``meshes.scene.AortaScene`` and the centre line's inside check, as ``load_anatomy``
  does.

``--noise S`` jitters every vertex by S mm (Gaussian), like a segmentation's roughness. The
files are removed afterwards unless ``--keep``. The numbers are in docs/real-anatomy.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from _common import print_header, timed


def aorta_tube(n_faces: int, noise_mm: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An open aorta-like tube of about ``n_faces`` triangles: vertices (V, 3) mm, faces (F, 3)."""
    from scipy.interpolate import CubicSpline

    n_around = int(round(np.sqrt(n_faces / 8)))  # rings about 4x as many as the points per ring
    n_along = int(round(n_faces / 2 / n_around)) + 1
    ctrl = np.array(
        [
            [0, 0, 0],
            [2, -3, 80],
            [0, -8, 160],
            [5, -10, 230],
            [20, -5, 275],
            [40, 5, 290],
            [60, 15, 278],
            [72, 20, 250],
            [75, 22, 215],
        ],
        float,
    )
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(ctrl, axis=0), axis=1))]
    spline = CubicSpline(s, ctrl)
    t = np.linspace(0, s[-1], n_along)
    p, d, u = spline(t), spline(t, 1), t / s[-1]
    d /= np.linalg.norm(d, axis=1)[:, None]
    r = np.zeros_like(p)  # rotation-minimising frames (double reflection)
    r0 = np.cross(d[0], [1.0, 0.0, 0.0])
    r[0] = r0 / np.linalg.norm(r0)
    for i in range(len(p) - 1):
        v1 = p[i + 1] - p[i]
        c1 = v1 @ v1
        rl, tl = r[i] - 2 / c1 * (v1 @ r[i]) * v1, d[i] - 2 / c1 * (v1 @ d[i]) * v1
        v2 = d[i + 1] - tl
        r[i + 1] = rl - 2 / (v2 @ v2) * (v2 @ rl) * v2
    b = np.cross(d, r)
    rad = 10.0 + 4.0 * u**2
    th = 2 * np.pi * np.arange(n_around) / n_around
    v = (
        p[:, None]
        + rad[:, None, None] * (np.cos(th)[None, :, None] * r[:, None] + np.sin(th)[None, :, None] * b[:, None])
    ).reshape(-1, 3)
    if noise_mm > 0:
        v = v + np.random.default_rng(seed).normal(0.0, noise_mm, v.shape)
    i = np.arange(n_along - 1)[:, None] * n_around
    j = np.arange(n_around)[None]
    a, bb = i + j, i + (j + 1) % n_around
    f = np.concatenate(
        [
            np.stack([a, bb, bb + n_around], -1).reshape(-1, 3),
            np.stack([a, bb + n_around, a + n_around], -1).reshape(-1, 3),
        ]
    )
    return v, f


def write_stl(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    """Binary STL (normals left zero, as many exporters write them)."""
    rec = np.zeros(len(f), np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")]))
    rec["v"] = v[f]
    with open(path, "wb") as fh:
        fh.write(b"jaxcath benchmark tube".ljust(80, b" "))
        fh.write(np.uint32(len(f)).tobytes())
        fh.write(rec.tobytes())


def time_stages(path: Path) -> tuple[dict[str, float], str]:
    """Seconds per stage of loading ``path``, and one line on what repair did."""
    from jaxcath.anatomy.centerline import extract_centerline
    from jaxcath.anatomy.vessel_ends import candidate_ends
    from jaxcath.meshes.io import detect_units, read_mesh
    from jaxcath.meshes.repair import repair_mesh, validate_mesh
    from jaxcath.meshes.scene import AortaScene

    out: dict[str, float] = {}
    with timed(out, "read"):
        v, f = read_mesh(path)
    with timed(out, "repair"):
        validate_mesh(v, f, path.name)
        used = np.zeros(len(v), bool)
        used[f] = True
        scale, _, _ = detect_units(v[used], "auto", path.name)
        v, f, rep = repair_mesh(v * scale, f, path.name)
    with timed(out, "ends"):
        candidate_ends(v, f, rep.caps)
    with timed(out, "centre line"):
        res = extract_centerline(v, f, name=path.stem, caps=rep.caps)
    with timed(out, "scene"):
        AortaScene(v, f).outside(res.points)
    out["total"] = out["read"] + out["repair"] + out["centre line"] + out["scene"]
    warn = getattr(rep, "warnings", lambda name: ())(path.name)
    return out, f"{len(f):,} faces after repair: {rep.summary()}" + "".join(f"; {w}" for w in warn)


def header() -> None:
    import open3d
    import scipy

    print_header(scipy=scipy.__version__, open3d=open3d.__version__)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--faces", default="200000,2000000", help="comma-separated face counts")
    ap.add_argument("--noise", type=float, default=0.0, help="vertex jitter (mm, Gaussian)")
    ap.add_argument("--keep", action="store_true", help="keep the STL files under /tmp")
    args = ap.parse_args(argv)
    header()
    sizes = [int(x) for x in args.faces.split(",")]
    rows = {}
    for n in sizes:
        path = Path(f"/tmp/jaxcath_bench_tube_{n // 1000}k.stl")
        v, f = aorta_tube(n, args.noise)
        write_stl(path, v, f)
        print(f"{path}: {len(f):,} triangles, {path.stat().st_size / 2**20:.0f} MiB", flush=True)
        rows[n], what = time_stages(path)
        print(f"  {what}", flush=True)
        if not args.keep:
            path.unlink()
    names = list(next(iter(rows.values())))
    print(f"{'stage':<12}" + "".join(f"{n / 1e6:>10.1f} M" for n in sizes) + ("   ratio" if len(sizes) == 2 else ""))
    for k in names:
        ratio = f"{rows[sizes[1]][k] / max(rows[sizes[0]][k], 1e-9):8.1f}" if len(sizes) == 2 else ""
        print(f"{k:<12}" + "".join(f"{rows[n][k]:10.1f} s" for n in sizes) + ratio)
    return 0


if __name__ == "__main__":
    sys.exit(main())
