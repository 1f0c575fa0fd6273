"""Benchmark: eq. (10) exact (ray casting + nearest vertex) against faster paths.

On the catheter meshes of a sweep over a subset of configurations (the solutions of the
default study's fit at every position), measures:

1. exact: every catheter-mesh vertex ray-cast (Open3D occupancy), the outside ones matched to
   their nearest aorta vertex (SciPy k-d tree);
2. exact + screen (the sweep's path): rings provably inside skip the ray casting;
3. SDF grid: the narrow-band signed distance field of :func:`jaxcath.fields.sdf.build_sdf`
   (built once per aorta) sampled trilinearly in JAX (:func:`jaxcath.fields.sdf.sample_sdf`),
   with ``sum max(sdf, 0)^2`` as the hard surrogate (:func:`jaxcath.fields.sdf.sdf_penetration`).
   The field measures to the wall's triangles, eq. (10) to its vertices.

Prints the time of each and their agreement with the exact path.

    .venv/bin/python benchmarks/penetration.py [--every 5] [--grid-mm 1.0]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import print_header, timed


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--every", type=int, default=5, help="take every n-th configuration")
    ap.add_argument("--grid-mm", type=float, default=1.0)
    args = ap.parse_args(argv)
    from jaxcath import runtime

    runtime.xla_flags()
    runtime.enable_cache()
    import jax
    import jax.numpy as jnp

    from jaxcath import load_config, run_sweep
    from jaxcath.catheter.design import enumerate_configurations
    from jaxcath.fields.sdf import build_sdf, sample_sdf
    from jaxcath.meshes.scene import AortaScene
    from jaxcath.study.penetration import MeshRows, Poses, Screen, pose_and_screen

    print_header()
    cfg0 = load_config(None)
    names = [c.name for c in enumerate_configurations(cfg0.components, cfg0.design)][:: args.every]
    cfg = load_config(None, ["output.progress=false", "design.only=" + ",".join(names)])
    r = run_sweep(cfg)
    scene = AortaScene(r.aorta.vertices, r.aorta.faces)
    cl = r.aorta.centerline
    m = r.mesh_batch()
    N = r.n_problems
    f = lambda a, t=jnp.float32: jnp.asarray(a, t)
    r_in = scene.inscribed_radius(cl)
    # pose all meshes once (JAX), timed separately
    with timed() as t_pose:
        verts, sure = [], []
        B = 256
        for s in range(0, N, B):
            idx = np.arange(s, min(s + B, N))
            pad = np.concatenate([idx, np.full(B - len(idx), idx[0])])
            cc = r.c[pad]
            v, su = pose_and_screen(
                Poses(
                    f(r.q[pad]),
                    f(cl[r.j[pad]]),
                    f(r.w[pad]),
                    f(r.batch.part_length[cc]),
                    f(r.batch.part_actuator[cc], jnp.int32),
                ),
                MeshRows.take(m, cc, jnp.float32),
                Screen(f(cl), f(r_in)),
            )
            verts.append(np.asarray(v)[: len(idx)])
            sure.append(np.asarray(su)[: len(idx)])
        verts, sure = np.concatenate(verts), np.concatenate(sure)
    pose_s = t_pose.s
    mask = m.mask[r.c]
    n_vert = int(mask.sum())

    with timed() as t_exact:
        exact, n_out, _ = scene.penetration(verts, mask)
    exact_s = t_exact.s
    # the same with one ray per vertex (Open3D's default), to show why the package votes over 3
    one_ray = scene.outside
    scene.outside = lambda pts: one_ray(pts, nsamples=1)
    with timed() as t_exact1:
        exact1, _, _ = scene.penetration(verts, mask)
    exact1_s = t_exact1.s
    scene.outside = one_ray
    with timed() as t_screen:
        screened, _, _ = scene.penetration(verts, mask, sure)
    screen_s = t_screen.s

    with timed() as t_grid:
        grid = build_sdf(r.aorta.vertices, r.aorta.faces, args.grid_mm)
    grid_s = t_grid.s
    vals = jnp.asarray(grid.values, jnp.float32)

    sample = jax.jit(lambda pts: sample_sdf(vals, grid.origin, grid.spacing, pts))

    sdf = np.asarray(sample(jnp.asarray(verts[:1], jnp.float32)))  # compile
    with timed() as t_sdf:
        sdf = np.concatenate(
            [np.asarray(sample(jnp.asarray(verts[s : s + 512], jnp.float32))) for s in range(0, N, 512)]
        )
    sdf_s = t_sdf.s
    hard = np.sum(np.where(mask, np.maximum(sdf, 0.0) ** 2, 0.0), axis=1)
    out_exact = np.zeros_like(mask)
    flat = verts.reshape(-1, 3)[mask.reshape(-1)]
    out_exact[mask] = scene.outside(flat)
    agree = np.mean((sdf[mask] > 0) == out_exact[mask])

    def rel(a, b):
        return np.abs(a - b) / np.maximum(b, 1e-9)

    pos = exact > 0
    per_cfg_exact = np.bincount(r.c, exact)
    per_cfg_hard = np.bincount(r.c, hard)
    print(
        f"{len(names)} configurations, {N} problems, {n_vert:,} catheter-mesh vertices; "
        f"{int(pos.sum())} problems with penetration"
    )
    print(f"posing in JAX (with the screen): {pose_s:.2f} s")
    print(f"exact, every vertex ray-cast (3-ray vote): {exact_s:7.2f} s  ({n_vert / exact_s / 1e6:.2f} M vertices/s)")
    print(
        f"   with 1 ray (Open3D default): {exact1_s:.2f} s; problems that differ: {int(np.sum(exact1 != exact))}, "
        f"max |difference| {np.abs(exact1 - exact).max():.3g} mm^2"
    )
    print(
        f"exact + inside screen (default):   {screen_s:7.2f} s  ({exact_s / screen_s:.1f}x), "
        f"{sure[mask].mean():.1%} of vertices screened, max |difference| {np.abs(screened - exact).max():.3g} mm^2"
    )
    print(
        f"SDF grid {args.grid_mm} mm: build {grid_s:.1f} s once per aorta, sampling {sdf_s:.2f} s "
        f"({n_vert / sdf_s / 1e6:.1f} M vertices/s)"
    )
    print(
        f"   inside/outside agreement with ray casting: {agree:.4%}; median |sdf| error vs exact is not "
        f"defined inside, so d_p agreement: per problem with penetration median rel. error "
        f"{np.median(rel(hard[pos], exact[pos])):.1%}, per configuration sum_j d_pj median rel. error "
        f"{np.median(rel(per_cfg_hard[per_cfg_exact > 0], per_cfg_exact[per_cfg_exact > 0])):.1%}"
    )
    rank_e = np.argsort(np.argsort(per_cfg_exact))
    rank_h = np.argsort(np.argsort(per_cfg_hard))
    print(f"   rank correlation of per-configuration penetration (Spearman): {np.corrcoef(rank_e, rank_h)[0, 1]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
