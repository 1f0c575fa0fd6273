"""Benchmark: the mechanics stage on the default study, beside its geometric fit (issue 25).

    .venv/bin/python benchmarks/mechanics_study.py [--configs N] [--every K] [--float32] [key=value ...]

Runs the default sweep (the paper's study on the built-in aorta), then
:func:`jaxcath.study.mechanics.solve_catheters` on its solutions: every configuration's catheter
pushed along its positions as an elastic rod with wall contact. Prints the equilibria's statuses,
the time against the sweep's own fit time (issue 25's goal: <= 10x), the Newton iterations per
step, and the ten configurations with the largest wall force beside the geometric ranking's top
ten. ``--configs N`` takes the first N configurations of the geometric ranking, ``--every K``
every K-th position of each (a quicker look; the steps between positions are then K x 4 mm).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import ROOT, print_header, timed


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=0, help="only the geometric ranking's first N configurations")
    ap.add_argument("--every", type=int, default=1, help="every K-th position")
    ap.add_argument("--float32", action="store_true", help="the rods in float32 (default float64)")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(argv)

    from jaxcath import runtime

    runtime.setup()
    import jax

    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxcath import load_config, run_sweep
    from jaxcath.mechanics.newton import ROD_STATUS_NAMES
    from jaxcath.study.mechanics import RodModel, solve_catheters

    print_header()
    cfg = load_config(ROOT / "configs" / "default.toml", ["output.progress=false", *args.overrides])
    with timed() as t_sweep:
        r = run_sweep(cfg)
    fit_s = r.timings_s["fit"]
    ranked = np.argsort(r.scores.rank)  # configuration indices, best first
    C = len(r.batch.names)
    pick = np.sort(ranked[: args.configs]) if args.configs else np.arange(C)
    sel = np.flatnonzero(np.isin(r.c, pick))
    sel = np.concatenate([s[:: args.every] for s in np.split(sel, np.flatnonzero(np.diff(r.c[sel])) + 1)])
    print(
        f"sweep {t_sweep.s:.1f} s (fit {fit_s:.1f} s), {r.n_problems} problems; mechanics on {len(pick)} "
        f"configurations, {len(sel)} positions ({'float32' if args.float32 else 'float64'})",
        flush=True,
    )
    model = RodModel()
    dt = jnp.float32 if args.float32 else jnp.float64
    with timed() as t1:
        m = solve_catheters(
            r.batch, r.aorta, r.c[sel], r.j[sel], r.q[sel], r.w[sel], model=model, dtype=dt, chunk=len(pick)
        )
    with timed() as t2:
        m = solve_catheters(
            r.batch, r.aorta, r.c[sel], r.j[sel], r.q[sel], r.w[sel], model=model, dtype=dt, chunk=len(pick)
        )
    counts = {ROD_STATUS_NAMES[int(k)]: int(np.sum(m.status == k)) for k in np.unique(m.status)}
    conv = np.mean(m.status == 0)
    its = m.step_iterations[pick]
    print(
        f"mechanics: {t1.s:.1f} s first call (compile included), {t2.s:.1f} s second = {t2.s / fit_s:.1f}x the "
        f"geometric fit ({fit_s:.1f} s); statuses {counts} ({conv:.1%} converged, goal >= 99%)"
    )
    print(
        f"Newton iterations per step: median {np.median(its):.0f}, p95 {np.percentile(its, 95):.0f}, "
        f"max {its.max()}; multiplier updates per position: median {np.median(m.updates):.0f}, "
        f"max {m.updates.max()}"
    )
    fmax = np.zeros(C)
    np.maximum.at(fmax, r.c[sel], m.force_max)
    names = np.asarray(r.batch.names)
    top_f = pick[np.argsort(fmax[pick])][:10]
    print(f"{'geometric rank':<28} {'least wall force':<28}")
    geo = [g for g in ranked if g in set(pick.tolist())]
    for k in range(min(10, len(pick))):
        g = geo[k]
        print(f"{names[g]:<14} {fmax[g]:>8.3f} N    {names[top_f[k]]:<14} {fmax[top_f[k]]:>8.3f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
