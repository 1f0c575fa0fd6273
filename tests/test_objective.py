"""Eq. (4) and its residual form against brute-force numpy."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.fit.objective import correspondences, curve_residuals, point_to_point_objective


def _brute_eq4(p, q):
    d = np.linalg.norm(p[:, None] - q[None], axis=-1)
    return 0.5 * (np.mean(d.min(1) ** 2) + np.mean(d.min(0) ** 2))


def _brute_point_to_polyline(x, curve):
    best = np.full(len(x), np.inf)
    for a, b in zip(curve[:-1], curve[1:]):
        t = np.clip(((x - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
        best = np.minimum(best, np.linalg.norm(x - (a + t[:, None] * (b - a)), axis=1))
    return best


def _curves(rng, n=40, m=25):
    s = np.linspace(0, 1, n)
    p = np.stack([60 * s, 10 * np.sin(3 * s), 5 * s**2], 1) + rng.normal(scale=0.3, size=(n, 3))
    t = np.linspace(0, 1.1, m)
    q = np.stack([55 * t, 9 * np.sin(3 * t) + 1, 4 * t], 1)
    return p, q


def test_point_to_point_matches_numpy_with_masks():
    rng = np.random.default_rng(0)
    p, q = _curves(rng)
    pm = np.ones(len(p), bool)
    qm = np.ones(len(q), bool)
    pm[-7:] = False
    qm[-4:] = False
    # padding holds garbage that must not matter
    pp, qq = p.copy(), q.copy()
    pp[~pm] = 1e3
    qq[~qm] = -1e3
    got = point_to_point_objective(jnp.array(pp), jnp.array(pm), jnp.array(qq), jnp.array(qm))
    np.testing.assert_allclose(got, _brute_eq4(p[pm], q[qm]), rtol=1e-12)


@pytest.mark.slow
def test_segment_residuals_match_brute_force():
    rng = np.random.default_rng(1)
    p, q = _curves(rng)
    pm, qm = np.ones(len(p), bool), np.ones(len(q), bool)
    seg_p, seg_q = correspondences(jnp.array(p), jnp.array(pm), jnp.array(q), jnp.array(qm), True)
    r1 = curve_residuals(jnp.array(p), jnp.array(pm), jnp.array(q), jnp.array(qm), seg_p, True)
    r2 = curve_residuals(jnp.array(q), jnp.array(qm), jnp.array(p), jnp.array(pm), seg_q, True)
    d1 = _brute_point_to_polyline(p, q)
    d2 = _brute_point_to_polyline(q, p)
    # nearest-vertex-then-adjacent-segment equals the exact polyline distance on smooth curves
    np.testing.assert_allclose(np.linalg.norm(r1, axis=1) * np.sqrt(2 * len(p)), d1, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(r2, axis=1) * np.sqrt(2 * len(q)), d2, rtol=1e-9, atol=1e-9)
    F = float(jnp.sum(r1**2) + jnp.sum(r2**2))
    np.testing.assert_allclose(F, 0.5 * (np.mean(d1**2) + np.mean(d2**2)), rtol=1e-9)
    # the segment distance never exceeds the vertex distance of eq. (3)
    assert F <= _brute_eq4(p, q) + 1e-12


def test_point_mode_residuals_are_eq3():
    rng = np.random.default_rng(2)
    p, q = _curves(rng)
    pm, qm = np.ones(len(p), bool), np.ones(len(q), bool)
    a, b = correspondences(jnp.array(p), jnp.array(pm), jnp.array(q), jnp.array(qm), False)
    r1 = curve_residuals(jnp.array(p), jnp.array(pm), jnp.array(q), jnp.array(qm), a, False)
    r2 = curve_residuals(jnp.array(q), jnp.array(qm), jnp.array(p), jnp.array(pm), b, False)
    np.testing.assert_allclose(float(jnp.sum(r1**2) + jnp.sum(r2**2)), _brute_eq4(p, q), rtol=1e-12)
