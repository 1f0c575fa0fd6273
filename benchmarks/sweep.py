"""Benchmark: the full default sweep, stage by stage.

Prints the stage timings (aorta, compile, fit, centre lines, catheter mesh templates,
penetration, score, write, figures), the wall time, the peak memory of this process and the
throughput in problems and solver lanes per second. Run from the repository root:

    .venv/bin/python benchmarks/sweep.py [key=value ...]

The compilation cache is off unless ``--warm`` is given (then it uses JAXCATH_CACHE_DIR or
``~/.cache/jaxcath/xla`` and runs the sweep twice, reporting the second run).
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile

from _common import print_header, timed


def main(argv: list[str]) -> int:
    warm = "--warm" in argv
    overrides = [a for a in argv if a != "--warm"]
    from jaxcath import runtime
    from jaxcath.fit.runner import default_workers

    runtime.xla_flags()
    if warm:
        runtime.enable_cache()
    import jax  # noqa: F401  (after the XLA flags and the cache; the header reports it)

    from jaxcath import load_config, run_sweep, write_run

    cfg = load_config(
        os.path.join(os.path.dirname(__file__), "..", "configs", "default.toml"), ["output.progress=false"] + overrides
    )
    runs = 2 if warm else 1
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs):
            with timed() as tw:
                result = run_sweep(cfg)
                write_run(result, tmp, figures=cfg.output.figures)
    wall = tw.s
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    t = dict(result.timings_s)
    print_header(solver_threads=default_workers())
    print(
        f"sweep: {result.batch.n_configs} configurations, {result.n_problems} problems, "
        f"{result.n_lanes} lanes ({'warm cache' if warm else 'cold, no cache'})"
    )
    for k in ("aorta", "compile", "fit", "centerlines", "meshes", "penetration", "score"):
        print(f"  {k:<12} {t.get(k, float('nan')):8.2f} s")
    print(f"  {'sweep total':<12} {t['total']:8.2f} s")
    print(f"  {'write+figs':<12} {wall - t['total']:8.2f} s")
    print(f"wall (sweep + write + figures): {wall:.2f} s; peak memory {peak_gib:.2f} GiB")
    print(
        f"throughput: {result.n_problems / t['fit']:.0f} problems/s, {result.n_lanes / t['fit']:.0f} lanes/s "
        f"in the fit; {result.n_problems / wall:.0f} problems/s end to end"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
