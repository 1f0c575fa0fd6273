"""Where one LM iteration's time goes: each kernel of the solver timed alone, per-problem
(``vmap`` of :mod:`jaxcath.fit`'s reference kernels) against lane-minor
(:mod:`jaxcath.fit.lanes`, what the sweep runs), on the same sampled problems of the default
study (float32, one XLA:CPU device, no shard_map).

    .venv/bin/python benchmarks/lane_profile.py [lanes, default 128]

One segment iteration is "normal equations" plus one "trial" (points, correspondences, cost).
"""

import os
import sys

from _common import best_of, print_header

os.environ["XLA_FLAGS"] = "--xla_cpu_experimental_ynn_fusion_type=-reduce"
import jax
import jax.numpy as jnp
import numpy as np

from jaxcath.anatomy.builtin import builtin_aorta
from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.config import load_config
from jaxcath.fit import lane_chain as lc
from jaxcath.fit import lanes as ls
from jaxcath.fit.initial import geometric_starts, positions
from jaxcath.fit.problem import gather_problem, make_sweep_data, to_lanes, window_size
from jaxcath.fit.reference import (
    problem_correspondences,
    problem_points,
    problem_residuals,
    residuals_and_jacobian,
    solve_problem,
)
from jaxcath.fit.solution import FitOptions

B = int(sys.argv[1]) if len(sys.argv) > 1 else 128
cfg = load_config()
K = 2
b = pack_designs(enumerate_configurations(cfg.components, cfg.design), cfg.design, n_parts=3 * K + 3, n_actuators=K)
cl = builtin_aorta().centerline
T = window_size(b.length.max(), cl)
data = make_sweep_data(b, cl, T, jnp.float32)
pos = positions(cl, b.length)
c = np.concatenate([np.full(len(x), i) for i, x in enumerate(pos)])
j = np.concatenate(pos)
sel = np.random.default_rng(0).choice(len(c), B, replace=False)
c, j = c[sel], j[sel]
q0, w0 = geometric_starts(cl, b, c, j)
q0 = jnp.asarray(q0[:, 0], jnp.float32)
w0 = jnp.asarray(w0[:, 0], jnp.float32)
cj = jnp.asarray(c, jnp.int32), jnp.asarray(j, jnp.int32)
rho = jnp.float32(10.0)
pbs = jax.jit(jax.vmap(lambda ci, ji: gather_problem(data, ci, ji, T)))(*cj)
L = jax.jit(to_lanes)(pbs)
qL, wL, lam = q0.T, jnp.moveaxis(w0, 0, -1), jnp.zeros(B, jnp.float32)


def bench(f, *a):
    """Best of 5 x 10 calls, ms per call, and the result (compiled and run once first)."""
    f = jax.jit(f)

    def ten():
        for _ in range(10):
            r = f(*a)
        return r

    best, _, r = best_of(ten, 5, warmup=1)
    return best / 10 * 1e3, r


V = jax.vmap
pv = lambda pb, q, w: problem_points(pb, q, w)
corr_v = bench(V(lambda pb, q, w: problem_correspondences(pb, pv(pb, q, w), True)), pbs, q0, w0)[1]
corr_l = bench(lambda L, q, w: ls.correspondences(L, lc.points(q, L.origin, w, L.chain), True), L, qL, wL)[1]


def normal_v(pb, q, w, c1, c2):
    r, J = residuals_and_jacobian(pb, q, w, (c1, c2), 0.0, rho, True)
    return J.T @ J, J.T @ r


rows = [
    ("chain points", (V(pv), pbs, q0, w0), (lambda L, q, w: lc.points(q, L.origin, w, L.chain), L, qL, wL)),
    (
        "points + correspondences",
        (V(lambda pb, q, w: problem_correspondences(pb, pv(pb, q, w), True)), pbs, q0, w0),
        (lambda L, q, w: ls.correspondences(L, lc.points(q, L.origin, w, L.chain), True), L, qL, wL),
    ),
    (
        "trial: points + corr + cost",
        (
            V(
                lambda pb, q, w: jnp.sum(
                    problem_residuals(pb, q, w, problem_correspondences(pb, pv(pb, q, w), True), 0.0, rho, True)[0] ** 2
                )
            ),
            pbs,
            q0,
            w0,
        ),
        (
            lambda L, q, w: ls.cost(
                L, q, w, ls.correspondences(L, lc.points(q, L.origin, w, L.chain), True), lam, rho, True
            ),
            L,
            qL,
            wL,
        ),
    ),
    (
        "normal equations (J^T J, J^T r)",
        (V(normal_v), pbs, q0, w0, *corr_v),
        (lambda L, q, w, c: ls.normal_equations(L, q, w, c, lam, rho, True)[:2], L, qL, wL, corr_l),
    ),
]
print_header()
print(f"{B} lanes, one device; ms per call (best of 5 x 10)")
print(f"{'kernel':34s} {'vmap':>9s} {'lane-minor':>11s} {'speed-up':>9s}")
for name, (fv, *av), (fl, *al) in rows:
    tv, tl = bench(fv, *av)[0], bench(fl, *al)[0]
    print(f"{name:34s} {tv:9.2f} {tl:11.2f} {tv / tl:8.1f}x")
opts = FitOptions(polish_iterations=2)
tv = bench(V(lambda pb, q, w: solve_problem(pb, q, w, opts, 2, 2)), pbs, q0, w0)[0]
tl = bench(lambda L, q, w: ls.solve_lanes(L, q, w, opts, 2, 2), L, qL, wL)[0]
print(f"{'whole solve (2 x 2 + 2 polish)':34s} {tv:9.2f} {tl:11.2f} {tv / tl:8.1f}x")
