"""Where one LM iteration's time goes: each per-lane kernel of the solver timed alone, on 512
sampled problems of the default study (float32, one XLA:CPU device, no shard_map).

    .venv/bin/python benchmarks/lane_profile.py

One iteration is "jacobian + normal eqs + solve" plus one "trial cost".
"""
import os, time
os.environ["XLA_FLAGS"] = "--xla_cpu_experimental_ynn_fusion_type=-reduce"
import jax, jax.numpy as jnp, numpy as np
from jaxcath.config import load_config
from jaxcath.design import enumerate_configurations, pack_designs
from jaxcath.aorta import builtin_aorta
from jaxcath.fit import make_sweep_data, window_size, gather_problem, residuals_and_jacobian, problem_points, _correspondences, _residuals
from jaxcath.initial import positions, geometric_starts
from jaxcath.kinematics import chain_points

cfg = load_config()
K = 2
cs = enumerate_configurations(cfg.components, cfg.design)
b = pack_designs(cs, cfg.design, n_parts=3 * K + 3, n_actuators=K)
a = builtin_aorta()
cl = a.centerline
T = window_size(b.length.max(), cl)
data = make_sweep_data(b, cl, T, jnp.float32)
pos = positions(cl, b.length)
c = np.concatenate([np.full(len(x), i) for i, x in enumerate(pos)]); j = np.concatenate(pos)
rng = np.random.default_rng(0); sel = rng.choice(len(c), 512, replace=False)
c, j = c[sel], j[sel]
q0, w0 = geometric_starts(cl, b, c, j)
q0 = jnp.asarray(q0[:, 0], jnp.float32); w0 = jnp.asarray(w0[:, 0], jnp.float32)
cj = jnp.asarray(c, jnp.int32), jnp.asarray(j, jnp.int32)
rho = jnp.float32(10.0)

def pb(ci, ji): return gather_problem(data, ci, ji, T)
f_points = jax.jit(jax.vmap(lambda ci, ji, q, w: problem_points(pb(ci, ji), q, w)))
f_corr = jax.jit(jax.vmap(lambda ci, ji, q, w: _correspondences(pb(ci, ji), problem_points(pb(ci, ji), q, w), True)))
corr = f_corr(*cj, q0, w0)
f_cost = jax.jit(jax.vmap(lambda ci, ji, q, w: jnp.sum(_residuals(pb(ci, ji), q, w, _correspondences(pb(ci, ji), problem_points(pb(ci, ji), q, w), True), 0.0, rho, True)[0] ** 2)))
f_jac = jax.jit(jax.vmap(lambda ci, ji, q, w, c1, c2: residuals_and_jacobian(pb(ci, ji), q, w, (c1, c2), 0.0, rho, True)))
def local(ci, ji, w):
    p = pb(ci, ji)
    ident = jnp.array([1.0, 0, 0, 0], jnp.float32)
    f = lambda wf: chain_points(ident, jnp.zeros(3, jnp.float32), wf.reshape(K, 2), p.part_length, p.part_actuator, p.sample_part, p.sample_s)
    return jax.jacfwd(f)(w.ravel())
f_local = jax.jit(jax.vmap(local))
f_gather = jax.jit(jax.vmap(lambda ci, ji: pb(ci, ji).window))
def hsolve(ci, ji, q, w, c1, c2):
    r, J = residuals_and_jacobian(pb(ci, ji), q, w, (c1, c2), 0.0, rho, True)
    H = J.T @ J; g = J.T @ r
    return jnp.linalg.solve(H + 1e-3 * jnp.eye(7), -g)
f_step = jax.jit(jax.vmap(hsolve))
for name, f, args in [("gather window", f_gather, cj), ("chain points", f_points, (*cj, q0, w0)), ("points+correspondences", f_corr, (*cj, q0, w0)),
                      ("trial cost (points+corr+residuals)", f_cost, (*cj, q0, w0)), ("jacfwd of local chain only", f_local, (*cj, w0)),
                      ("residuals_and_jacobian", f_jac, (*cj, q0, w0, *corr)), ("jacobian + normal eqs + solve", f_step, (*cj, q0, w0, *corr))]:
    jax.block_until_ready(f(*args))
    t = time.perf_counter()
    for _ in range(10):
        jax.block_until_ready(f(*args))
    print(f"{name:40s} {(time.perf_counter() - t) / 10 * 1e3:7.2f} ms / 512 lanes")
print("P", b.sample_part.shape, "T", T, "NP", b.part_length.shape)
