"""Benchmark: eq. (10) as the sweep computes it against the signed-distance surrogate.

Runs the default sweep on the built-in aorta, builds the narrow-band signed distance field of
its wall (:func:`jaxcath.fields.sdf.build_sdf`), poses every problem's catheter mesh at its
solution and sums ``max(sdf, 0)^2`` over its vertices in JAX
(:func:`jaxcath.fields.sdf.sdf_penetration`, batched and compiled, in chunks of at most
``penetration.chunk_vertices`` vertices, as the sweep's own stage). Reports:

1. the field's build time;
2. the Spearman rank correlation, over the configurations, of ``d_p = sqrt(sum_j d_pj)``
   from the field against the sweep's eq. (10) (``scores.d_p``);
3. the share of problems where both agree on touching the wall or not (``d_pj > 0``);
4. the time of the field's pass against the sweep's penetration stage.

Eq. (10) measures an outside vertex to the nearest aorta-mesh *vertex*, the field to the
nearest point of the *triangles*, so the field reads somewhat less; the ranking is what the
score uses. Run from the repository root:

    .venv/bin/python benchmarks/penetration_agreement.py [--spacing-mm 1.0] [--band-mm 6.0] [key=value ...]
"""

from __future__ import annotations

import argparse
import os
import sys
from types import SimpleNamespace

import numpy as np
from _common import print_header, timed


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacing-mm", type=float, default=1.0, help="voxel edge of the field")
    ap.add_argument("--band-mm", type=float, default=6.0, help="half-width of the exact band")
    ap.add_argument("--builds", type=int, default=3, help="time the field's build this many times")
    args, overrides = ap.parse_known_args(argv)
    from jaxcath import runtime

    runtime.setup()
    import jax
    import jax.numpy as jnp
    from scipy.stats import spearmanr

    from jaxcath import load_config, run_sweep
    from jaxcath.catheter.mesh import pose_mesh
    from jaxcath.fields.sdf import build_sdf, sdf_penetration
    from jaxcath.study.penetration import penetrate

    cfg = load_config(
        os.path.join(os.path.dirname(__file__), "..", "configs", "default.toml"), ["output.progress=false"] + overrides
    )
    with timed() as t_sweep:
        r = run_sweep(cfg)
    sweep_s = t_sweep.s
    aorta, m, N = r.aorta, r.mesh_batch(), r.n_problems
    dtype = cfg.fit.array_dtype

    builds = []
    for _ in range(max(1, args.builds)):
        with timed() as t_build:
            grid = build_sdf(aorta.vertices, aorta.faces, args.spacing_mm, args.band_mm)
        builds.append(t_build.s)

    @jax.jit
    def chunk_penetration(values, origin, spacing, q, o, w, pl, pa, rp, rs, rg, rad, mask):
        def one(q, o, w, pl, pa, rp, rs, rg, rad, mk):
            verts, _ = pose_mesh(q, o, w, pl, pa, rp, rs, rg, rad)
            return sdf_penetration(values, origin, spacing, verts, mk)

        return jax.vmap(one)(q, o, w, pl, pa, rp, rs, rg, rad, mask)

    V = m.part.shape[1]
    B = max(1, min(N, cfg.penetration.chunk_vertices // V))
    cl = aorta.centerline
    values = jnp.asarray(grid.values, dtype)
    origin, spacing = jnp.asarray(grid.origin, dtype), jnp.asarray(grid.spacing, dtype)

    def sdf_pass() -> np.ndarray:
        arr = lambda a, t=dtype: jnp.asarray(a, t)  # noqa: E731
        out = np.zeros(N)
        for start in range(0, N, B):
            idx = np.arange(start, min(start + B, N))
            pad = np.concatenate([idx, np.full(B - len(idx), idx[0])])
            cc = r.c[pad]
            p = chunk_penetration(
                values,
                origin,
                spacing,
                arr(r.q[pad]),
                arr(cl[r.j[pad]]),
                arr(r.w[pad]),
                arr(r.batch.part_length[cc]),
                arr(r.batch.part_actuator[cc], jnp.int32),
                arr(m.ring_part[cc], jnp.int32),
                arr(m.ring_s[cc]),
                arr(m.ring[cc], jnp.int32),
                arr(m.radial[cc]),
                jnp.asarray(m.mask[cc]),
            )
            out[idx] = np.asarray(p, np.float64)[: len(idx)]
        return out

    with timed() as t_first:
        pen_sdf = sdf_pass()  # compiles
    first_s = t_first.s
    with timed() as t_sdf:
        pen_sdf = sdf_pass()
    sdf_s = t_sdf.s

    # the sweep's stage once more, in this warm process (the sweep's own timing may include
    # compiling its posing program)
    with timed() as t_exact_warm:
        pen_exact = penetrate(
            cfg.penetration, aorta.scene(), m, r.batch, r.c, cl[r.j], SimpleNamespace(q=r.q, w=r.w), dtype, cl
        ).d_p
    exact_warm_s = t_exact_warm.s
    assert np.array_equal(np.nan_to_num(pen_exact, nan=-1.0), np.nan_to_num(r.penetration, nan=-1.0))

    C = r.batch.n_configs
    dp_exact = r.scores.d_p
    dp_sdf = np.sqrt(np.bincount(r.c, weights=np.nan_to_num(pen_sdf, nan=0.0), minlength=C))
    ok = np.isfinite(dp_exact) & np.isfinite(dp_sdf)
    rho = spearmanr(dp_exact[ok], dp_sdf[ok]).statistic
    fin = np.isfinite(r.penetration) & np.isfinite(pen_sdf)
    touch_e, touch_s = r.penetration[fin] > 0, pen_sdf[fin] > 0
    agree = np.mean(touch_e == touch_s)
    both = (r.penetration > 0) & (pen_sdf > 0) & fin
    ratio = np.median(pen_sdf[both] / r.penetration[both]) if both.any() else float("nan")
    top = 10
    top_e = set(np.argsort(-np.where(ok, dp_exact, -np.inf))[:top])
    top_s = set(np.argsort(-np.where(ok, dp_sdf, -np.inf))[:top])
    n_vert = int(m.mask[r.c].sum())

    print_header()
    print(f"sweep: {C} configurations, {N} problems, {n_vert:,} catheter-mesh vertices; {sweep_s:.1f} s")
    print(
        f"field: {grid.values.shape} voxels of {grid.spacing} mm, band {grid.band_mm} mm, "
        f"{grid.values.nbytes / 2**20:.1f} MiB"
    )
    rows = [
        ("SDF build (s)", f"{np.median(builds):.2f} (median of {len(builds)}; {min(builds):.2f}-{max(builds):.2f})"),
        ("Spearman rho of d_p over configurations", f"{rho:.4f} ({int(ok.sum())} configurations; goal >= 0.95)"),
        (f"top {top} by d_p in common", f"{len(top_e & top_s)}"),
        (
            "problems agreeing on touching (d_pj > 0)",
            f"{agree:.2%} (eq. 10: {touch_e.sum()}, SDF: {touch_s.sum()}, both: {int(both.sum())} of {fin.sum()})",
        ),
        ("median d_pj ratio SDF / eq. 10 (both > 0)", f"{ratio:.3f}"),
        ("SDF pass: pose + sample (s)", f"{sdf_s:.2f} warm; first {first_s:.2f} (compiles); {B} problems a chunk"),
        (
            "sweep penetration stage (s)",
            f"{r.timings_s['penetration']:.2f} in the sweep; {exact_warm_s:.2f} rerun warm",
        ),
    ]
    edges = [0.0, 1.0, 10.0, 100.0, 1e3, 1e4, np.inf]  # mm^2
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = both & (r.penetration >= lo) & (r.penetration < hi)
        if sel.any():
            q = np.percentile(pen_sdf[sel] / r.penetration[sel], [5, 50, 95])
            rows.append(
                (
                    f"  ratio where eq. 10 d_pj in [{lo:g}, {hi:g}) mm^2",
                    f"median {q[1]:.3f} (5-95%: {q[0]:.3f}-{q[2]:.3f}), {int(sel.sum())} problems",
                )
            )
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
