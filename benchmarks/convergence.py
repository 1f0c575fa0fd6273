"""Benchmark: how the fit ends, under the defaults and against a fully converged run, side by side.

For each setting (the configured fit; the same with ``fit.iterations=20 fit.outer_iterations=6
fit.polish_iterations=6``, "fully converged"), on the same study in one process: the problem
statuses by cause (an actuator on its curvature bound, eq. (6) active), the lanes solved (the
finish's compacted re-runs included), the fit time, and how far each configuration's d_p,
theta and score (eq. 11) are from the fully converged run's, with the top 10 compared.

    .venv/bin/python benchmarks/convergence.py [key=value ...]       # e.g. design.delta_mm=80
"""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
from _common import print_header


def main(argv: list[str]) -> int:
    from jaxcath import runtime
    from jaxcath.fit.runner import default_workers

    runtime.xla_flags()
    runtime.enable_cache()  # compile time is benchmarks/compile_time.py's subject, not this one's
    import jax  # noqa: F401  (after the XLA flags; the header reports it)

    from jaxcath import load_config, run_sweep

    cfg = load_config(
        os.path.join(os.path.dirname(__file__), "..", "configs", "default.toml"), ["output.progress=false"] + argv
    )
    print_header(solver_threads=default_workers())
    full = dataclasses.replace(
        cfg, fit=dataclasses.replace(cfg.fit, iterations=20, outer_iterations=6, polish_iterations=6)
    )
    runs = {}
    for label, c in (("configured", cfg), ("fully converged", full)):
        r = run_sweep(c)
        runs[label] = r
        f = c.fit
        print(
            f"{label:>16} ({f.iterations} x {f.outer_iterations} steps, polish {f.polish_iterations}, "
            f"finish passes {f.finish_passes}): {r.n_problems} problems, {r.n_lanes} lanes "
            f"({r.n_lanes / r.n_problems:.2f} per problem), fit {r.timings_s['fit']:.1f} s"
        )
        lim = np.mean(r.status == 1)
        print(f"{'':>16} problem status: {r.status_causes().describe(r.status)}; at the limit {lim:.2%}")
    a, b = runs["configured"].scores, runs["fully converged"].scores
    for name, x, y in (("d_p (mm)", a.d_p, b.d_p), ("theta (rad)", a.theta, b.theta), ("score", a.score, b.score)):
        d = np.abs(np.asarray(x, float) - np.asarray(y, float))
        d = d[np.isfinite(d)]
        print(
            f"configured vs fully converged, {name:<11}: max |diff| {d.max():.3g}, median {np.median(d):.2g}, "
            f"configurations over 1e-3: {int((d > 1e-3).sum())} of {len(d)}"
        )
    names = runs["configured"].batch.names
    top = lambda s: [names[i] for i in s.order[:10]]
    print(f"top 10 equal: {top(a) == top(b)}; configured: {', '.join(top(a))}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
