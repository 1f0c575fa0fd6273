"""Convergence of the fit (issue 24): the active set on eq. (8)'s bound, the finish stage's
warm-started, compacted re-runs, and hard problems of the default study that must converge."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.fit.loop import active_set_system
from jaxcath.fit.solution import CONVERGED, ITERATION_LIMIT, StatusCauses


def _spd(rng, n):
    m = rng.normal(size=(n, n))
    return m @ m.T + n * np.eye(n)


@pytest.mark.parametrize("outward", [True, False])
def test_active_set_step_is_the_tangent_space_solve(outward):
    """An actuator on its rim with an outward gradient: the step solves the system reduced to
    the rim's tangent space (a numpy twin with an explicit basis Z); inward: the full system."""
    rng = np.random.default_rng(0)
    K, nd = 2, 7
    A, g = _spd(rng, nd), rng.normal(size=nd)
    w = np.array([[0.03, -0.04], [0.01, 0.0]])  # actuator 0 on its rim |w| = 0.05
    rim = np.array([True, False])
    n0 = w[0] / np.linalg.norm(w[0])
    # make the gradient's radial part outward (g . w < 0: descent increases |w|) or inward
    g[3:5] = g[3:5] - n0 * (g[3:5] @ n0) + (-1.0 if outward else 1.0) * n0
    Ar, gr = active_set_system(jnp.asarray(A), jnp.asarray(g), jnp.asarray(w), jnp.asarray(rim))
    delta = np.linalg.solve(np.asarray(Ar), -np.asarray(gr))
    if outward:
        v = np.zeros(nd)
        v[3:5] = n0
        Z = np.linalg.svd(np.eye(nd) - np.outer(v, v))[0][:, : nd - 1]  # basis of v's complement
        ref = Z @ np.linalg.solve(Z.T @ A @ Z, -Z.T @ g)
        assert abs(delta @ v) < 1e-12
    else:
        ref = np.linalg.solve(A, -g)
    np.testing.assert_allclose(delta, ref, rtol=1e-9, atol=1e-12)
    assert K == w.shape[0]


def test_active_set_system_batched_lanes_equal_one_by_one():
    """The lane-minor call (trailing lane axis) equals the call per lane."""
    rng = np.random.default_rng(1)
    B, nd = 5, 7
    A = np.stack([_spd(rng, nd) for _ in range(B)], axis=-1)
    g = rng.normal(size=(nd, B))
    w = rng.normal(size=(2, 2, B)) * 0.02
    rim = rng.random((2, B)) < 0.6
    Ab, gb = active_set_system(jnp.asarray(A), jnp.asarray(g), jnp.asarray(w), jnp.asarray(rim))
    for b in range(B):
        A1, g1 = active_set_system(jnp.asarray(A[..., b]), jnp.asarray(g[:, b]), jnp.asarray(w[..., b]), rim[:, b])
        np.testing.assert_allclose(np.asarray(Ab)[..., b], np.asarray(A1), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(gb)[:, b], np.asarray(g1), rtol=1e-12, atol=1e-12)


def test_status_causes_count_bounds_and_hinges():
    w = np.array([[[0.03, 0.04], [0, 0]], [[0.01, 0.0], [0, 0]]])
    km = np.array([[0.05, 0.0], [0.05, 0.0]])
    causes = StatusCauses.of(w, km, np.array([0.5, 1e-4]), np.array([0.0, 2.0]), 1e-3)
    assert causes.on_bound.tolist() == [True, False]
    assert causes.hinge_active.tolist() == [False, True]
    line = causes.describe(np.array([CONVERGED, ITERATION_LIMIT]))
    assert line.startswith("1 converged (1 on a curvature bound), 1 iteration limit (1 at eq. (6))")
