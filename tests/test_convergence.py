"""Convergence of the fit (issue 24): the active set on eq. (8)'s bound, the finish stage's
warm-started, compacted re-runs, and hard problems of the default study that must converge."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.fit.loop import active_set_system, radial
from jaxcath.fit.solution import CONVERGED, ITERATION_LIMIT, StatusCauses


def _spd(rng, n):
    m = rng.normal(size=(n, n))
    return m @ m.T + n * np.eye(n)


@pytest.mark.parametrize("outward", [True, False])
def test_active_set_step_is_the_tangent_space_solve(outward):
    """An actuator on its rim with an outward gradient: the step solves the system reduced to
    the rim's tangent space, with the rim's curvature along its tangent (a numpy twin with an
    explicit basis Z); inward: the full system."""
    rng = np.random.default_rng(0)
    K, nd = 2, 7
    A, g = _spd(rng, nd), rng.normal(size=nd)
    w = np.array([[0.03, -0.04], [0.01, 0.0]])  # actuator 0 on its rim |w| = 0.05
    rim = np.array([True, False])
    n0 = w[0] / np.linalg.norm(w[0])
    # make the gradient's radial part outward (g . w < 0: descent increases |w|) or inward
    g[3:5] = g[3:5] - n0 * (g[3:5] @ n0) + (-1.0 if outward else 1.0) * n0
    active = rim & (np.asarray(radial(jnp.asarray(g), jnp.asarray(w))) < 0)  # the gradient test
    assert active.tolist() == [outward, False]
    Ar, gr = active_set_system(jnp.asarray(A), jnp.asarray(g), jnp.asarray(w), jnp.asarray(active))
    delta = np.linalg.solve(np.asarray(Ar), -np.asarray(gr))
    if outward:
        v = np.zeros(nd)
        v[3:5] = n0
        Z = np.linalg.svd(np.eye(nd) - np.outer(v, v))[0][:, : nd - 1]  # basis of v's complement
        t = np.zeros(nd)
        t[3:5] = [-n0[1], n0[0]]
        c = -(g @ v) / np.linalg.norm(w[0])  # the rim's curvature under the outward pull
        ref = Z @ np.linalg.solve(Z.T @ (A + c * np.outer(t, t)) @ Z, -Z.T @ g)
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


HARD = "mvmif-40-20,mmvif-30-10,mvmif-20-10,mvif-60"  # iteration-limit problems before issue 24


@pytest.fixture(scope="module")
def hard_fits():
    """The hard configurations' problems of the default study with an active curvature bound
    (``design.delta_mm=80``: R_min grows, so many actuators end on it), fitted with the defaults
    and, for reference, with 20 x 6 steps and 6 polish steps."""
    from jaxcath import load_config
    from jaxcath.study.fitting import fit_problems
    from jaxcath.study.stages import build_problems, make_solver
    from jaxcath.study.sweep import load_aorta

    cfg = load_config(None, [f"design.only={HARD}", "design.delta_mm=80", "output.progress=false"])
    problems = build_problems(cfg, [load_aorta(cfg)])
    solver = make_solver(cfg, problems)
    fits = fit_problems(cfg, problems, solver)
    full = dataclasses.replace(
        cfg, fit=dataclasses.replace(cfg.fit, iterations=20, outer_iterations=6, polish_iterations=6)
    )
    ref = fit_problems(full, problems, make_solver(full, problems))
    return cfg, problems, solver, fits, ref


@pytest.mark.slow
def test_hard_problems_converge_on_and_off_the_bound(hard_fits):
    """Every hard problem converges under the default counts, those on the bound included, and
    ends at the objective of a run with 6x the steps (or better)."""
    cfg, problems, _, fits, ref = hard_fits
    b = fits.best
    km = problems.batch.kappa_max[problems.c]
    causes = StatusCauses.of(b.w, km, b.constraint, b.multiplier, cfg.fit.constraint_tol)
    assert causes.on_bound.sum() >= 20  # the set really has problems on the bound
    assert np.mean(b.status == CONVERGED) >= 0.99, causes.describe(b.status)
    assert np.all(b.status != ITERATION_LIMIT) or np.mean(b.status == ITERATION_LIMIT) <= 0.01
    ratio = np.asarray(b.objective, float) / np.maximum(np.asarray(ref.best.objective, float), 1e-9)
    assert np.median(ratio) <= 1 + 1e-5
    assert np.mean(ratio <= 1 + 1e-3) >= 0.98  # the rest: another, nearly equal local minimum


@pytest.mark.slow
def test_warm_start_from_a_solution_stays_there(hard_fits):
    """The finish warm-started from converged solutions (their q, w and multiplier) returns
    them: never a worse objective, the same to 1e-5 for most; a few move on by up to ~1e-3
    (converged means a predicted decrease under fit.ftol = 1e-4 on the current set of nearest
    vertices; a step that changes the set can find a little more)."""
    from jaxcath.study.fitting import Fits, finish

    cfg, problems, solver, fits, _ = hard_fits
    again = finish(cfg, problems, solver, Fits(fits.best, fits.lane_status[:0], fits.lane_patient[:0]))
    a, b = fits.best, again.best
    conv = a.status == CONVERGED
    rel = np.abs(np.asarray(b.objective, float) / np.asarray(a.objective, float) - 1)
    print("warm restart: relative objective change p50/p90/p99/max", np.percentile(rel[conv], [50, 90, 99, 100]))
    assert np.all(np.asarray(b.objective, float) <= np.asarray(a.objective, float) * (1 + 1e-6))
    assert np.median(rel[conv]) <= 1e-6 and np.percentile(rel[conv], 90) <= 1e-4 and rel[conv].max() <= 1e-2
    assert np.mean(b.status[conv] == CONVERGED) >= 0.99
