"""Cold compile time and size of the solver's chunk program, and its run time per lane.

    .venv/bin/python benchmarks/compile_time.py [--variants] [--classes] [--no-peak] [KEY=VALUE ...]

For the default study's chunk program (``jaxcath.fit.runner.chunk_program``, exactly as the
sweep's :class:`~jaxcath.fit.LaneSolver` compiles it) with JAX's persistent compile cache off:
seconds to trace and lower, seconds of XLA's compile, the optimized HLO's size (lines of
``compiled.as_text()``), ``compiled.cost_analysis()``'s FLOPs per lane, and one chunk's run time
per lane (best of 5, the default fit's 2 x 2 steps and 2 polish steps, one call at a time).

The cost analysis counts each ``while`` body once (the step counts are traced), so a second
FLOPs figure, "executed", adds up the kernels of one LM step (normal equations, linear solve,
trial), each compiled alone, times the steps the default fit runs; against the run time it
gives GFLOP/s, compared with this machine's float32 peak: the best of 5 ``jnp.dot`` of two
2048 x 2048 float32 matrices in a child process pinned to one core (and one on all cores).

``--variants`` compiles the same program with other forms of the lane kernel's normal
equations (``lanes.gram``) and linear solve (``lanes.cholesky_solve``), side by side in one run.
``--classes`` also compiles the three size-class programs of a 6,447-configuration design space
(``design.max_actuators=3 design.length_step_mm=5``; no sweep is run). ``KEY=VALUE`` overrides
the study's configuration.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

os.environ["JAXCATH_CACHE_DIR"] = ""  # no persistent cache: cold compiles

import jax
import jax.numpy as jnp
import numpy as np
from _common import ROOT, best_of, print_header

import jaxcath.runtime
from jaxcath.config import load_config
from jaxcath.fit import lane_chain as lc
from jaxcath.fit import lanes as ls
from jaxcath.fit.problem import gather_lanes
from jaxcath.fit.runner import chunk_program, solver_compiler_options
from jaxcath.study.fitting import geometric_guesses
from jaxcath.study.stages import build_problems
from jaxcath.study.sweep import load_aorta

jax.config.update("jax_enable_compilation_cache", False)

PEAK_N = 2048
ROUNDS = 5


def peak_child() -> None:
    """Run in the child: best of 5 float32 matmuls, GFLOP/s on this process's cores."""
    x = jax.random.normal(jax.random.key(0), (PEAK_N, PEAK_N), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    best = best_of(lambda: f(x), 5, warmup=1)[0]
    print(2 * PEAK_N**3 / best / 1e9)


def peak_gflops(cores: int | None) -> float:
    """Float32 matmul GFLOP/s of a child process (pinned to one core when ``cores == 1``)."""
    pin = f"import os; os.sched_setaffinity(0, {{{sorted(os.sched_getaffinity(0))[0]}}}); " if cores == 1 else ""
    code = f"{pin}import sys; sys.argv = ['x', '--peak-child']; exec(open({__file__!r}).read())"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.dirname(__file__), *sys.path])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return float(out.stdout.split()[-1])


# ----------------------------------------------------------------------------------------------
# variants of the lane kernel's pieces (lanes.gram, lanes.cholesky_solve), swapped in by name


def gram_dot(wt, J, r, ws=None, u=None, ur=None):
    """lanes.gram as two batched contractions over (channel, point), the lane axis the batch."""
    dims = (((1, 2), (1, 2)), ((3,), (3,)))
    Jw = wt[None, None] * J
    H = jnp.moveaxis(jax.lax.dot_general(Jw, J, dims), 0, -1)  # (B, nd, nd) -> (nd, nd, B)
    g = jnp.sum(Jw * r[None], axis=(1, 2))
    if u is not None:
        uw = ws[None] * u
        H = H - jnp.moveaxis(jax.lax.dot_general(uw, u, (((1,), (1,)), ((2,), (2,)))), 0, -1)
        g = g - jnp.sum(uw * ur[None], axis=1)
    return H, g


def gram_stacked(wt, J, r, ws=None, u=None, ur=None):
    """lanes.gram with every upper-triangle entry and g stacked: one (28 + 7, m, B) reduction."""
    nd = J.shape[0]
    d3 = ls._dot3
    pairs = [(i, j) for i in range(nd) for j in range(i, nd)]
    rows = [wt * d3(J[i], J[j]) - (ws * u[i] * u[j] if u is not None else 0.0) for i, j in pairs]
    rows += [wt * d3(J[i], r) - (ws * ur * u[i] if u is not None else 0.0) for i in range(nd)]
    sums = jnp.sum(jnp.stack(rows), axis=1)
    upper = dict(zip(pairs, sums))
    H = jnp.stack([jnp.stack([upper[min(i, j), max(i, j)] for j in range(nd)]) for i in range(nd)])
    return H, sums[len(pairs) :]


def chol_columns(A, b):
    """lanes.cholesky_solve right-looking: one column (and its rank-1 update) at a time."""
    n = A.shape[0]
    cols = []
    for j in range(n):
        d = jnp.sqrt(A[0, 0])
        col = A[:, 0] / d  # (n - j, B): L[j:, j]
        cols.append(col)
        A = A[1:, 1:] - col[1:, None] * col[None, 1:]
    y = []
    for j in range(n):
        yj = b[0] / cols[j][0]
        y.append(yj)
        b = b[1:] - cols[j][1:] * yj
    x = [None] * n
    rhs = jnp.stack(y)
    for j in reversed(range(n)):
        x[j] = rhs[j] / cols[j][0]
        rhs = rhs[:j] - jnp.stack([cols[k][j - k] for k in range(j)]) * x[j] if j else rhs
    return jnp.stack(x)


def chol_loop(A, b):
    """lanes.cholesky_solve as fori_loops over the columns, (n, n, B) updates masked."""
    n = A.shape[0]
    idx = jnp.arange(n)

    def fac(j, carry):
        A, L = carry
        d = jnp.sqrt(A[j, j])
        col = jnp.where((idx >= j)[:, None], A[:, j] / d, 0.0)
        return A - col[:, None] * col[None], L.at[:, j].set(col)

    _, L = jax.lax.fori_loop(0, n, fac, (A, jnp.zeros_like(A)))

    def fwd(j, y):
        yj = (b[j] - jnp.sum(L[j] * y, axis=0)) / L[j, j]
        return y.at[j].set(yj)

    y = jax.lax.fori_loop(0, n, fwd, jnp.zeros_like(b))

    def bwd(k, x):
        j = n - 1 - k
        xj = (y[j] - jnp.sum(L[:, j] * x, axis=0)) / L[j, j]
        return x.at[j].set(xj)

    return jax.lax.fori_loop(0, n, bwd, jnp.zeros_like(b))


def frames_unrolled(R0, t0, chain, pw):
    """lane_chain.frames before issue 24: each part's arc formulas written out in the unrolled
    composition (NP copies in the program)."""
    Rs, ts = [], []
    R, t = R0, t0
    for k in range(chain.part_length.shape[0]):
        Rs.append(R)
        ts.append(t)
        L, wk = chain.part_length[k], pw[:, k]
        t = t + lc.matvec(R, lc.arc_position(L, wk))
        R = lc.matmul(R, lc.arc_rotation(L, wk))
    return jnp.stack(Rs, axis=-2), jnp.stack(ts, axis=-2)


def loop_at(rev: str):
    """jaxcath.fit.loop's ``solve`` as of git revision ``rev`` (the method before a change)."""
    import types

    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:jaxcath/fit/loop.py"], capture_output=True, text=True, check=True
    ).stdout
    mod = types.ModuleType(f"jaxcath.fit.loop_{rev}")
    mod.__package__ = "jaxcath.fit"
    exec(compile(src, f"loop.py@{rev}", "exec"), mod.__dict__)
    return mod.solve


#: before issue 24's one step: the polish traced its own copy of the LM step (static mode)
TWO_STEPS = "95a1106"

VARIANTS = {
    "current": {},
    f"two steps (loop.py@{TWO_STEPS})": {"solve": lambda *a: loop_at(TWO_STEPS)(*a)},
    "gram=dot_general": {"gram": gram_dot},
    "gram=stacked": {"gram": gram_stacked},
    "solve=columns": {"cholesky_solve": chol_columns},
    "solve=fori_loop": {"cholesky_solve": chol_loop},
    "gram=stacked solve=columns": {"gram": gram_stacked, "cholesky_solve": chol_columns},
    "frames=unrolled": {"frames": frames_unrolled},
}


class patched:
    """Swap lanes.py's functions for a variant's while a program is traced."""

    def __init__(self, swaps: dict):
        self.swaps, self.saved = swaps, {}

    def __enter__(self):
        for k, f in self.swaps.items():
            mod = lc if k == "frames" else ls
            self.saved[k] = getattr(mod, k)
            setattr(mod, k, f)

    def __exit__(self, *exc):
        for k, f in self.saved.items():
            setattr(lc if k == "frames" else ls, k, f)


# ----------------------------------------------------------------------------------------------


def flops_of(compiled) -> float:
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, list | tuple) else ca
    return float(ca.get("flops", float("nan")))


def study(overrides):
    cfg = load_config("configs/default.toml", list(overrides) + ["output.progress=false"])
    problems = build_problems(cfg, [load_aorta(cfg)])
    return cfg, problems


def chunk_args(cfg, problems, B: int, cls: int = 0):
    """A chunk of B real lanes (the first geometric start of B spread-out problems of class ``cls``)."""
    from jaxcath.fit.solution import FitOptions

    opts = FitOptions.from_config(cfg.fit)
    _, q0, w0 = geometric_guesses(cfg.fit, problems)
    ok = np.arange(problems.n)
    if problems.config_class is not None and len(problems.classes):
        ok = ok[problems.config_class[problems.c] == cls]
    rows = ok[np.linspace(0, len(ok) - 1, B).astype(int)]
    dt = problems.dtype
    args = (
        problems.data,
        jnp.asarray(problems.c[rows], jnp.int32),
        jnp.asarray(problems.j[rows], jnp.int32),
        jnp.asarray(q0[rows, 0], dt),
        jnp.asarray(w0[rows, 0], dt),
        jnp.asarray(cfg.fit.iterations, jnp.int32),
        jnp.asarray(cfg.fit.outer_iterations, jnp.int32),
        jnp.asarray(0, jnp.int32),  # the first pass: no polish (study.fitting.finish polishes)
        jnp.zeros(B, dt),
    )
    return opts, args


POLISH = 2  # the finish stage's first polish (fit.polish_iterations)


def polish_args_of(args):
    """The finish stage's call on the same lanes: no rounds, POLISH point-to-point steps."""
    z = jnp.asarray(0, jnp.int32)
    return (*args[:5], z, z, jnp.asarray(POLISH, jnp.int32), args[8])


def measure(cfg, problems, B, cls=0, run=True):
    """(lower s, compile s, HLO lines, FLOPs per lane, run us per lane, compiled) of one chunk program."""
    opts, args = chunk_args(cfg, problems, B, cls)
    P, T = problems.classes[cls] if problems.classes else (None, problems.window)
    full = P is None or P >= problems.data.sample_s.shape[1]
    t0 = time.perf_counter()
    lowered = chunk_program(opts, T, None if full else P).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    lines = len(compiled.as_text().splitlines())
    us = run_us(compiled, args, B) if run else float("nan")
    return t1 - t0, t2 - t1, lines, flops_of(compiled) / B, us, compiled, args


def run_us(compiled, args, B, n=5):
    """Best-of-n us per lane of the first pass's call and of the polish's call on the same lanes."""
    pol = polish_args_of(args)
    return (
        best_of(lambda: compiled(*args), n, warmup=1)[0] / B * 1e6,
        best_of(lambda: compiled(*pol), n, warmup=1)[0] / B * 1e6,
    )


def executed_flops(cfg, problems, B) -> float:
    """FLOPs per lane the first pass's call executes: its kernels' cost analyses times their
    counts (the active-set projection and the multiplier updates left out: small)."""

    opts, args = chunk_args(cfg, problems, B)
    data, c, j, q0, w0 = args[:5]
    T = problems.window
    K = w0.shape[1]
    nd = 3 + 2 * K
    q, w = q0.T, jnp.moveaxis(w0, 0, -1)
    lam = jnp.zeros(B, q.dtype)
    rho = jnp.asarray(opts.rho, q.dtype)
    co = solver_compiler_options()

    def cost(f, *a):
        return flops_of(jax.jit(f, compiler_options=co).lower(*a).compile()) / B

    def trial(data, c, j, q, w, seg):
        L = gather_lanes(data, c, j, T)
        ops = ls.lane_ops(L, opts)
        return ops.trial(q, w, lam, rho, seg)

    def normal(data, c, j, q, w, seg):
        L = gather_lanes(data, c, j, T)
        corr = ls.correspondences(L, lc.points(q, L.origin, w, L.chain), seg)
        return ls.normal_equations(L, q, w, corr, lam, rho, seg)[:2]

    A = jnp.broadcast_to(jnp.eye(nd, dtype=q.dtype)[:, :, None], (nd, nd, B))
    gather_only = cost(lambda data, c, j: gather_lanes(data, c, j, T).window, data, c, j)
    f_trial = {s: cost(lambda *a, s=s: trial(*a, s), data, c, j, q, w) - gather_only for s in (True, False)}
    f_normal = {s: cost(lambda *a, s=s: normal(*a, s), data, c, j, q, w) - gather_only for s in (True, False)}
    f_normal = {s: f_normal[s] - f_trial[s] for s in f_normal}  # its correspondences: a trial's
    f_solve = cost(ls.cholesky_solve, A, jnp.ones((nd, B), q.dtype))
    steps = cfg.fit.iterations * cfg.fit.outer_iterations
    seg = opts.segment
    per_step = f_normal[seg] + f_solve + f_trial[seg]
    return gather_only + f_trial[seg] + steps * per_step  # the first pass's call (no polish)


def main(argv):
    jaxcath.runtime.xla_flags()  # before JAX starts its backend (the first computation)
    flags = {a for a in argv if a.startswith("--")}  # --only=NAME,NAME: those variants
    overrides = [a for a in argv if not a.startswith("--")]
    print_header()
    cfg, problems = study(overrides)
    B = cfg.fit.chunk_size
    print(
        f"default study: {problems.n} problems, chunk {B} lanes, window {problems.window}, "
        f"{problems.data.sample_s.shape[1]} catheter samples; persistent cache off"
    )
    pick = [a.split("=", 1)[1].split(",") for a in flags if a.startswith("--only=")]
    names = pick[0] if pick else list(VARIANTS) if "--variants" in flags else ["current"]
    rows = {}
    for name in names:  # compile all first, then time them in turns (a shared machine drifts)
        with patched(VARIANTS[name]):
            rows[name] = measure(cfg, problems, B, run=False)
    runs = {name: [] for name in names}
    for _ in range(ROUNDS):
        for name in names:
            compiled, args = rows[name][5:]
            runs[name].append(run_us(compiled, args, B, 3))
    print(
        f"{'program':30s} {'lower s':>8s} {'XLA s':>7s} {'HLO lines':>10s} {'MFLOP/lane':>11s} "
        f"{'fit us/lane':>12s} {'polish us/lane':>15s}"
    )
    best = {name: [min(r[i] for r in runs[name]) for i in range(2)] for name in names}
    for name in names:
        lo, co, lines, fl = rows[name][:4]
        (fit, pol), (b_fit, b_pol) = best[name], best[names[0]]
        print(
            f"{name:30s} {lo:8.2f} {co:7.2f} {lines:10d} {fl / 1e6:11.3f} "
            f"{fit:6.1f} ({fit / b_fit:.3f}x) {pol:7.1f} ({pol / b_pol:.3f}x)"
        )
    print(
        f"(fit: {cfg.fit.iterations} x {cfg.fit.outer_iterations} steps, no polish; polish: {POLISH} steps, the "
        f"finish stage's call; best of {ROUNDS} turns x 3 calls, the variants in turn; lower and XLA: one cold "
        "compile each)"
    )
    us = best[names[0]][0]

    ex = executed_flops(cfg, problems, B)
    print(f"executed FLOPs per lane (kernels x step counts): {ex / 1e6:.3f} M; {ex / us / 1e3:.2f} GFLOP/s on one call")
    if "--no-peak" not in flags:
        p1, pall = peak_gflops(1), peak_gflops(None)
        print(
            f"float32 peak ({PEAK_N}^3 jnp.dot, best of 5): {p1:.1f} GFLOP/s on 1 core, {pall:.1f} on all; "
            f"the chunk program: {ex / us / 1e3 / p1:.1%} of one core's"
        )

    if "--classes" in flags:
        cfg3, pr3 = study(["design.max_actuators=3", "design.length_step_mm=5", *overrides])
        print(f"size classes of {len(pr3.configs)} configurations ({pr3.n} problems): {pr3.classes}")
        tot = 0.0
        for k in range(len(pr3.classes)):
            lo, co, lines, fl, (fit, pol), _, _ = measure(cfg3, pr3, B, k)
            tot += lo + co
            name = f"class {k} {pr3.classes[k]}"
            print(f"{name:30s} {lo:8.2f} {co:7.2f} {lines:10d} {fl / 1e6:11.3f} {fit:6.1f} {'':8s} {pol:7.1f}")
        print(f"three classes: {tot:.1f} s cold")


if __name__ == "__main__":
    if "--peak-child" in sys.argv:
        peak_child()
    else:
        main(sys.argv[1:])
