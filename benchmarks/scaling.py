"""Benchmark: fit time and peak memory against the number of problems (10^2 .. 10^5).

Problems are the (configuration, position) pairs of the default study on the built-in aorta,
one geometric start each, cycled to reach the size (10^5 is 13 times the default study), so
the cost per problem is the same at every size: what is measured is how the batched solver
scales. (A finer aorta would also lengthen each problem's window C2,r.) Every size runs in its
own process, so its peak memory is its own. The cost should grow linearly and memory stay
bounded by the chunk size.

    .venv/bin/python benchmarks/scaling.py [--sizes 100,1000,10000,100000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from _common import print_header

CHILD = r"""
import json, resource, sys
sys.path.insert(0, sys.argv[2])  # benchmarks/, for _common
import numpy as np
from _common import timed
from jaxcath import runtime
runtime.setup()
import jax.numpy as jnp
from jaxcath import load_config
from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.fit import FitOptions, LaneSolver, geometric_starts, make_sweep_data, positions, window_size
from jaxcath.study.sweep import load_aorta
n = int(sys.argv[1])
spacing = 3.97
cfg = load_config(None, ["output.progress=false"])
cs = enumerate_configurations(cfg.components, cfg.design)
b = pack_designs(cs, cfg.design, n_parts=9, n_actuators=2)
cl = load_aorta(cfg).centerline
pos = positions(cl, b.length)
c_all = np.concatenate([np.full(len(p), i) for i, p in enumerate(pos)])
j_all = np.concatenate(pos)
pick = np.random.default_rng(0).permutation(np.resize(np.arange(len(c_all)), n))
c, j = c_all[pick], j_all[pick]
q0, w0 = geometric_starts(cl, b, c, j)
T = window_size(b.length.max(), cl)
s = LaneSolver(make_sweep_data(b, cl, T), FitOptions.from_config(cfg.fit), T, cfg.fit.chunk_size, 2)
comp = s.compile()
with timed() as fit:
    r = s.solve(c, j, q0[:, 0], w0[:, 0], cfg.fit.iterations, cfg.fit.outer_iterations)
print(json.dumps({"problems": int(len(c)), "spacing_mm": spacing, "window": T, "compile_s": comp, "fit_s": fit.s,
                  "peak_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
                  "finite": float(np.isfinite(r.objective).mean())}))
"""


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100,1000,10000,100000")
    args = ap.parse_args(argv)
    import jax  # noqa: F401  (for the header's JAX line; each size runs in its own process)

    print_header()
    rows = []
    here = str(Path(__file__).resolve().parent)
    for n in [int(x) for x in args.sizes.split(",")]:
        out = subprocess.run([sys.executable, "-c", CHILD, str(n), here], capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(
            f"{r['problems']:>7} problems (spacing {r['spacing_mm']:.3f} mm, window {r['window']}): "
            f"fit {r['fit_s']:7.2f} s = {1e3 * r['fit_s'] / r['problems']:.3f} ms/problem, "
            f"compile {r['compile_s']:.1f} s, peak {r['peak_gib']:.2f} GiB, finite {r['finite']:.0%}",
            flush=True,
        )
    if len(rows) > 1:
        a, z = rows[0], rows[-1]
        print(f"time ratio {z['fit_s'] / a['fit_s']:.1f} for {z['problems'] / a['problems']:.0f}x the problems")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
