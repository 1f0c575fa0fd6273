"""Benchmark: the batched JAX fit against the paper's SLSQP, same problems, same starts.

On a seeded sample of problems across all configurations of the default study (2 per
configuration by default, 220 problems), both solvers start from the same initial guesses
per problem: the configured geometric starts, and the 2 neighbouring positions' first-pass solutions
of the batched solver. Each keeps its best. The batched solver runs them as the sweep does:
the geometric starts with ``fit.iterations`` x ``fit.outer_iterations``, the neighbour
starts with ``fit.neighbour_iterations`` x ``fit.neighbour_rounds``; SLSQP runs every start to convergence (``maxiter`` 100). Printed: time per problem of both and their
ratio, the compile time (separately), and the distribution of F_jax / F_slsqp on eq. (4)
point-to-point as written. Then the full default sweep's fit throughput and its solver
quality per family (status counts, which kind of start won).

    .venv/bin/python benchmarks/fit_vs_slsqp.py [--per-config 2] [--seed 0] [--repeats 5] [--no-sweep]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-config", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--maxiter", type=int, default=100)
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    from jaxcath import runtime
    from jaxcath.fit import default_workers

    runtime.xla_flags()
    import jax
    import jax.numpy as jnp

    import slsqp_reference as ref
    from jaxcath import load_config
    from jaxcath.design import enumerate_configurations, pack_designs
    from jaxcath.fit import LaneSolver, make_sweep_data, window_size
    from jaxcath.initial import geometric_starts, neighbour_starts, positions
    from jaxcath.sweep import _select_best, _take, fit_options, geometric_kinds, load_aorta

    cfg = load_config(os.path.join(os.path.dirname(__file__), "..", "configs", "default.toml"),
                      ["output.progress=false"])
    K = cfg.design.max_actuators
    configs = enumerate_configurations(cfg.components, cfg.design)
    batch = pack_designs(configs, cfg.design, n_parts=3 * K + 3, n_actuators=K)
    aorta = load_aorta(cfg)
    cl = aorta.centerline
    pos = positions(cl, batch.length)
    rng = np.random.default_rng(args.seed)
    sc, sj = [], []
    for ci, p in enumerate(pos):
        pick = rng.choice(p, size=min(args.per_config, len(p)), replace=False)
        sc += [ci] * len(pick)
        sj += list(np.sort(pick))
    sc, sj = np.array(sc, np.int32), np.array(sj, np.int32)
    N = len(sc)
    # neighbours, to build the neighbour starts exactly as the sweep does
    nb_c = np.concatenate([sc, sc, sc])
    nb_j = np.concatenate([sj - 1, sj, sj + 1])
    ok = np.zeros(len(nb_c), bool)
    for ci, p in enumerate(pos):
        m = nb_c == ci
        ok[m] = np.isin(nb_j[m], p)
    key = np.unique(np.stack([nb_c[ok], nb_j[ok]], 1), axis=0)
    uc, uj = key[:, 0].astype(np.int32), key[:, 1].astype(np.int32)

    T = window_size(batch.length.max(), cl)
    data = make_sweep_data(batch, cl, T, jnp.float32)
    results = {}
    for mode in ("segment", "point"):
        opts = fit_options(cfg)
        opts = type(opts)(**{**opts.__dict__, "segment": mode == "segment"})
        solver = LaneSolver(data, opts, T, cfg.fit.chunk_size, K)
        t0 = time.perf_counter()
        compile_s = solver.compile()
        # pass 1 over the sample and its neighbours (untimed: it only makes the neighbour starts)
        kinds = geometric_kinds(cfg)
        G = len(kinds)
        q0u, w0u = geometric_starts(cl, batch, uc, uj)
        q0u, w0u = q0u[:, kinds], w0u[:, kinds]
        lu = solver.solve(np.repeat(uc, G), np.repeat(uj, G), q0u.reshape(-1, 4), w0u.reshape(-1, K, 2))
        bu = _take(lu, _select_best(lu["objective"], lu["status"], G), G)
        qn_all, wn_all = neighbour_starts(uc, uj, bu["q"], bu["w"])
        where = {(int(a), int(b)): i for i, (a, b) in enumerate(zip(uc, uj))}
        rows = np.array([where[(int(a), int(b))] for a, b in zip(sc, sj)])
        qn, wn = qn_all[rows], wn_all[rows]
        q0, w0 = geometric_starts(cl, batch, sc, sj)
        starts_q = np.concatenate([q0[:, kinds], qn], axis=1)  # (N, G + 2, 4)
        starts_w = np.concatenate([w0[:, kinds], wn], axis=1)
        S = starts_q.shape[1]
        # timed as the sweep runs them: the geometric starts with fit.iterations, the
        # neighbour starts with fit.neighbour_iterations (same compiled program)
        # the sample's fit takes a fraction of a second: timed args.repeats times, the median
        # reported (the results are the same every time)
        fit_runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            lg = solver.solve(np.repeat(sc, G), np.repeat(sj, G), q0[:, kinds].reshape(-1, 4),
                              w0[:, kinds].reshape(-1, K, 2))
            ln = solver.solve(np.repeat(sc, 2), np.repeat(sj, 2), qn.reshape(-1, 4), wn.reshape(-1, K, 2),
                              iterations=cfg.fit.neighbour_iterations, rounds=cfg.fit.neighbour_rounds)
            fit_runs.append(time.perf_counter() - t0)
        fit_s = float(np.median(fit_runs))
        lanes = {k: np.concatenate([lg[k].reshape(N, G, *lg[k].shape[1:]), ln[k].reshape(N, 2, *ln[k].shape[1:])],
                                   axis=1).reshape(N * S, *lg[k].shape[1:]) for k in lg}
        idx = _select_best(lanes["objective"], lanes["status"], S)
        best = _take(lanes, idx, S)
        results[mode] = dict(compile=compile_s, fit=fit_s, fit_range=(min(fit_runs), max(fit_runs)),
                             F=best["objective_point"], status=best["status"],
                             starts_q=starts_q, starts_w=starts_w, kind=idx)

    # SLSQP, one problem and one start at a time, from the same starts
    t0 = time.perf_counter()
    F_ref = np.empty(N)
    nit = []
    viol = 0
    sq, sw = results["segment"]["starts_q"], results["segment"]["starts_w"]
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
    slsqp_s = time.perf_counter() - t0

    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; jax {jax.__version__} "
          f"({jax.default_backend()}, {default_workers()} solver threads)")
    print(f"sample: {N} problems over {len(set(sc.tolist()))} configurations, {sq.shape[1]} starts each "
          f"(seed {args.seed}); SLSQP maxiter {args.maxiter}, {np.mean(nit):.1f} iterations on average, "
          f"{viol} infeasible SLSQP results discarded")
    ms_ref = 1e3 * slsqp_s / N
    print(f"SLSQP (numpy, one at a time): {ms_ref:9.2f} ms/problem ({slsqp_s:.1f} s)")
    for mode, r in results.items():
        ms = 1e3 * r["fit"] / N
        ratio = r["F"] / np.maximum(F_ref, 1e-12)
        lo, hi = (1e3 * t / N for t in r["fit_range"])
        print(f"JAX batched, distance={mode:<7}: {ms:9.3f} ms/problem (median of {args.repeats}; {lo:.3f}-{hi:.3f}), "
              f"throughput {ms_ref / ms:7.0f}x SLSQP; compile {r['compile']:.1f} s (separate)")
        print(f"   F_jax/F_slsqp (eq. 4 point-to-point): median {np.median(ratio):.5f}, p95 "
              f"{np.percentile(ratio, 95):.4f}, worse by >1%: {np.mean(ratio > 1.01):.1%}, no worse: {np.mean(ratio <= 1):.0%}, "
              f"better by >1%: {np.mean(ratio < 0.99):.1%}")
    if args.no_sweep:
        return 0

    from jaxcath import run_sweep
    from jaxcath.fit import STATUS_NAMES
    from jaxcath.initial import START_KINDS

    r = run_sweep(cfg)
    print(f"full default sweep: {r.n_problems} problems, {r.n_lanes} lanes, fit {r.timings_s['fit']:.1f} s "
          f"= {1e3 * r.timings_s['fit'] / r.n_problems:.3f} ms/problem "
          f"({ms_ref / (1e3 * r.timings_s['fit'] / r.n_problems):.0f}x SLSQP's ms/problem above)")
    for fam in (1, 2):
        m = r.batch.family[r.c] == fam
        st = ", ".join(f"{STATUS_NAMES[k]} {np.sum(r.status[m] == k)}" for k in STATUS_NAMES)
        kinds = ", ".join(f"{START_KINDS[k]} {np.mean(r.start_kind[m] == k):.0%}" for k in range(5))
        print(f"   family {fam}: {m.sum()} problems; {st}; best start: {kinds}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
