"""Micro-benchmark: nearest-vertex correspondences from the full P x T distance matrix against a
band of candidates around the arc-length-matched index (+-10 aorta points, +-20 catheter points).

    .venv/bin/python benchmarks/band_correspondences.py

512 lanes, P = 121 catheter points, T = 68 aorta points, float32, one XLA:CPU device. It
prints the time of each kernel and whether the banded argmins equal the full ones on this
(gently curved) test case. The band is not used by the solver: see benchmarks/README.md.
"""

import os

from _common import best_of, print_header

os.environ["XLA_FLAGS"] = "--xla_cpu_experimental_ynn_fusion_type=-reduce"
import jax
import jax.numpy as jnp
import numpy as np

from jaxcath.fit.objective import correspondences, pairwise_sq

P, T, B, L = 121, 68, 512, 10
rng = np.random.default_rng(0)
s_q = np.arange(T) * 3.97
q = np.stack([np.cos(s_q / 60) * 60, np.sin(s_q / 60) * 60, 0 * s_q], -1)
s_p = np.arange(P) * 2.15
p = np.stack([np.cos(s_p / 60) * 58, np.sin(s_p / 60) * 58, 1 + 0 * s_p], -1)
pm = np.ones(P, bool)
qm = np.ones(T, bool)
qs = jnp.asarray(np.repeat(q[None], B, 0) + rng.normal(0, 0.5, (B, T, 3)), jnp.float32)
ps = jnp.asarray(np.repeat(p[None], B, 0) + rng.normal(0, 0.5, (B, P, 3)), jnp.float32)

full = jax.jit(jax.vmap(lambda p, q: correspondences(p, jnp.asarray(pm), q, jnp.asarray(qm), True)))


def banded(p, q):
    # catheter point i: aorta candidates around i*2.15/3.97; aorta point t: catheter around t*3.97/2.15
    c1 = jnp.clip(jnp.round(jnp.arange(P) * 2.15 / 3.97).astype(jnp.int32) - L, 0, T - 2 * L - 1)
    idx1 = c1[:, None] + jnp.arange(2 * L + 1)[None]  # (P, 2L+1)
    d1 = jnp.sum((p[:, None, :] - q[idx1]) ** 2, -1)
    a_p = jnp.take_along_axis(idx1, jnp.argmin(d1, 1)[:, None], 1)[:, 0]
    c2 = jnp.clip(jnp.round(jnp.arange(T) * 3.97 / 2.15).astype(jnp.int32) - 2 * L, 0, P - 4 * L - 1)
    idx2 = c2[:, None] + jnp.arange(4 * L + 1)[None]
    d2 = jnp.sum((q[:, None, :] - p[idx2]) ** 2, -1)
    a_q = jnp.take_along_axis(idx2, jnp.argmin(d2, 1)[:, None], 1)[:, 0]
    return a_p, a_q


band = jax.jit(jax.vmap(banded))
dense_only = jax.jit(jax.vmap(lambda p, q: (jnp.argmin(pairwise_sq(p, q), 1), jnp.argmin(pairwise_sq(p, q), 0))))
print_header()
for name, f in [("full (with segment refine)", full), ("dense argmins only", dense_only), ("banded argmins", band)]:
    _, times, _ = best_of(lambda: f(ps, qs), 20, warmup=1)
    print(f"{name}: {sum(times) / len(times) * 1e3:.2f} ms / {B} lanes (mean of 20, best {min(times) * 1e3:.2f})")
a = dense_only(ps, qs)
b = band(ps, qs)
print("same argmins:", bool(jnp.all(a[0] == b[0])), bool(jnp.all(a[1] == b[1])))
