"""Benchmark: the batched JAX fit against the paper's SLSQP, same problems, same starts.

On a seeded sample of problems across all configurations of the default study (2 per
configuration by default, 220 problems), both solvers start from the same initial guesses
per problem: the configured geometric starts, and the 2 neighbouring positions' first-pass
solutions of the batched solver. Each keeps its best. The batched solver runs them with the
sweep's own stages (:mod:`jaxcath.study.fitting`): the geometric starts with ``fit.iterations``
x ``fit.outer_iterations``, the neighbour starts with ``fit.neighbour_iterations`` x
``fit.neighbour_rounds``, then the finish (the polish of the kept start, the unconverged
again); SLSQP runs every start to convergence (``maxiter`` 100). Printed:
time per problem of both and their
ratio, the compile time (separately), and the distribution of F_jax / F_slsqp on eq. (4)
point-to-point as written. Then the full default sweep's fit throughput and its solver
quality per family (status counts, which kind of start won).

    .venv/bin/python benchmarks/fit_vs_slsqp.py [--per-config 2] [--seed 0] [--repeats 5] [--no-sweep]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np
from _common import best_of, print_header, timed


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-config", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--maxiter", type=int, default=100)
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    from jaxcath import runtime
    from jaxcath.fit.runner import default_workers

    runtime.xla_flags()
    import jax  # noqa: F401  (after the XLA flags; the header reports it)
    import slsqp_reference as ref

    from jaxcath import load_config
    from jaxcath.fit.solution import FitOptions
    from jaxcath.study.fitting import finish, geometric_guesses, neighbour_guesses, neighbour_pass, solve_starts
    from jaxcath.study.stages import build_problems, make_solver
    from jaxcath.study.sweep import load_aorta

    cfg = load_config(
        os.path.join(os.path.dirname(__file__), "..", "configs", "default.toml"), ["output.progress=false"]
    )
    print_header(solver_threads=default_workers())
    aorta = load_aorta(cfg)
    problems = build_problems(cfg, [aorta])  # the sweep's own stage: every problem of the study
    rng = np.random.default_rng(args.seed)
    sample = []
    for ci in range(problems.batch.n_configs):
        rows = np.nonzero(problems.c == ci)[0]
        sample += list(np.sort(rng.choice(rows, size=min(args.per_config, len(rows)), replace=False)))
    sample = np.array(sample)
    sc, sj = problems.c[sample], problems.j[sample]
    N = len(sample)
    # the sample and its neighbours (j - 1, j + 1), to build the neighbour starts exactly as
    # the sweep does: from the neighbours' first-pass solutions
    near = np.zeros(problems.n, bool)
    for d in (-1, 0, 1):
        near |= np.isin(problems.c * 100_000 + problems.j, sc * 100_000 + sj + d)
    union = np.nonzero(near)[0]
    rows_in_union = np.searchsorted(union, sample)
    sub_u, sub_s = problems.subset(union), problems.subset(sample)
    results = {}
    for mode in ("segment", "point"):
        fit_cfg = dataclasses.replace(cfg.fit, distance=mode)
        mode_cfg = dataclasses.replace(cfg, fit=fit_cfg)
        solver = make_solver(mode_cfg, problems)
        assert solver.opts == FitOptions.from_config(fit_cfg)
        compile_s = solver.compile()
        # pass 1 over the sample and its neighbours (untimed: it only makes the neighbour starts)
        qn, wn = (x[rows_in_union] for x in neighbour_guesses(sub_u, solve_starts(mode_cfg, sub_u, solver)))
        kinds, q0, w0 = geometric_guesses(fit_cfg, sub_s)
        starts_q = np.concatenate([q0, qn], axis=1)  # (N, G + 2, 4)
        starts_w = np.concatenate([w0, wn], axis=1)
        # timed as the sweep runs them (its own stages): the geometric starts with
        # fit.iterations, the neighbour starts with fit.neighbour_iterations. The sample's fit
        # takes a fraction of a second: timed args.repeats times, the median reported (the
        # results are the same every time)
        _, fit_runs, fits = best_of(
            lambda: finish(
                mode_cfg,
                sub_s,
                solver,
                neighbour_pass(mode_cfg, sub_s, solver, solve_starts(mode_cfg, sub_s, solver), guesses=(qn, wn)),
            ),
            args.repeats,
        )
        fit_s = float(np.median(fit_runs))
        results[mode] = dict(
            compile=compile_s,
            fit=fit_s,
            fit_range=(min(fit_runs), max(fit_runs)),
            F=fits.best.objective,
            status=fits.best.status,
            starts_q=starts_q,
            starts_w=starts_w,
            kind=fits.best.start_kind,
        )
    batch, cl = problems.batch, aorta.centerline

    # SLSQP, one problem and one start at a time, from the same starts
    F_ref = np.empty(N)
    nit = []
    viol = 0
    sq, sw = results["segment"]["starts_q"], results["segment"]["starts_w"]
    with timed() as t_ref:
        for n in range(N):
            pb = ref.Problem(batch, int(sc[n]), cl, int(sj[n]))
            best = np.inf
            for k in range(sq.shape[1]):
                x, F, res = pb.solve(sq[n, k], sw[n, k], maxiter=args.maxiter)
                nit.append(res.nit)
                feasible = abs(x[:4] @ x[:4] - 1) < 1e-3 and ref.quat_matrix(x[:4])[:, 0] @ pb.direction > -1e-3
                if feasible and F < best:
                    best = F
                viol += not feasible
            F_ref[n] = best
    slsqp_s = t_ref.s

    print(
        f"sample: {N} problems over {len(set(sc.tolist()))} configurations, {sq.shape[1]} starts each "
        f"(seed {args.seed}); SLSQP maxiter {args.maxiter}, {np.mean(nit):.1f} iterations on average, "
        f"{viol} infeasible SLSQP results discarded"
    )
    ms_ref = 1e3 * slsqp_s / N
    print(f"SLSQP (numpy, one at a time): {ms_ref:9.2f} ms/problem ({slsqp_s:.1f} s)")
    for mode, r in results.items():
        ms = 1e3 * r["fit"] / N
        ratio = r["F"] / np.maximum(F_ref, 1e-12)
        lo, hi = (1e3 * t / N for t in r["fit_range"])
        print(
            f"JAX batched, distance={mode:<7}: {ms:9.3f} ms/problem (median of {args.repeats}; {lo:.3f}-{hi:.3f}), "
            f"throughput {ms_ref / ms:7.0f}x SLSQP; compile {r['compile']:.1f} s (separate)"
        )
        print(
            f"   F_jax/F_slsqp (eq. 4 point-to-point): median {np.median(ratio):.5f}, p95 "
            f"{np.percentile(ratio, 95):.4f}, worse by >1%: {np.mean(ratio > 1.01):.1%}, "
            f"no worse: {np.mean(ratio <= 1):.0%}, "
            f"better by >1%: {np.mean(ratio < 0.99):.1%}"
        )
    if args.no_sweep:
        return 0

    from jaxcath import run_sweep
    from jaxcath.fit.initial import START_KINDS
    from jaxcath.fit.solution import STATUS_NAMES

    r = run_sweep(cfg)
    print(
        f"full default sweep: {r.n_problems} problems, {r.n_lanes} lanes, fit {r.timings_s['fit']:.1f} s "
        f"= {1e3 * r.timings_s['fit'] / r.n_problems:.3f} ms/problem "
        f"({ms_ref / (1e3 * r.timings_s['fit'] / r.n_problems):.0f}x SLSQP's ms/problem above)"
    )
    for fam in (1, 2):
        m = r.batch.family[r.c] == fam
        st = ", ".join(f"{STATUS_NAMES[k]} {np.sum(r.status[m] == k)}" for k in STATUS_NAMES)
        kinds = ", ".join(f"{START_KINDS[k]} {np.mean(r.start_kind[m] == k):.0%}" for k in range(5))
        print(f"   family {fam}: {m.sum()} problems; {st}; best start: {kinds}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
