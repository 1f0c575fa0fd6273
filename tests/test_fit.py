"""The batched solver: known solutions, constraints, jit == eager, vmap == loop, no recompile,
per-lane status instead of exceptions, gradients against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.catheter.kinematics import chain_points, quat_exp
from jaxcath.config import ComponentsConfig, DesignConfig
from jaxcath.fit.initial import geometric_starts, neighbour_starts, positions
from jaxcath.fit.problem import gather_problem, make_sweep_data, window_size
from jaxcath.fit.reference import problem_points, problem_residuals, solve_problem
from jaxcath.fit.runner import _COMPILED, LaneSolver, solve_chunk
from jaxcath.fit.solution import CONVERGED, NON_FINITE, FitOptions

OPTS = FitOptions(polish_iterations=0)  # 6 LM steps in each of 2 rounds, no polish
N_IT, N_ROUNDS = 6, 2
DESIGN = DesignConfig()
NAMES = ["mvmif-40-10", "mmvif-30-20", "vmif-20", "mvif-60"]


def _pose_curve(batch, ci, q, w, extra_mm=60.0):
    """A 'centre line' that the catheter of configuration ci fits exactly at j = 0: its own
    centre line at pose (q, w), resampled at 3.97 mm and continued straight beyond the tip."""
    s = np.linspace(0, batch.length[ci], 400)
    cum = np.r_[0, np.cumsum(batch.part_length[ci])]
    part = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, batch.part_length.shape[1] - 1)
    pts = np.asarray(
        chain_points(
            jnp.array(q),
            jnp.zeros(3),
            jnp.array(w),
            jnp.array(batch.part_length[ci]),
            jnp.array(batch.part_actuator[ci]),
            jnp.array(part),
            jnp.array(s - cum[part]),
        )
    )
    tip_dir = (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
    pts = np.concatenate([pts, pts[-1] + np.linspace(1, extra_mm, 60)[:, None] * tip_dir])
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    n = int(round(arc[-1] / 3.97))
    return np.stack([np.interp(np.linspace(0, arc[-1], n + 1), arc, pts[:, k]) for k in range(3)], 1)


@pytest.fixture(scope="module")
def setup():
    configs = [c for c in enumerate_configurations(ComponentsConfig(), DESIGN) if c.name in NAMES]
    batch = pack_designs(configs, DESIGN, n_parts=9, n_actuators=2)
    ci = [c.name for c in configs].index("mvmif-40-10")
    q_true = np.asarray(quat_exp(jnp.array([0.2, -0.4, 0.3])))
    w_true = np.array([[0.025, -0.015], [0.0, 0.04]])
    cl = _pose_curve(batch, ci, q_true, w_true)
    T = window_size(batch.length.max(), cl)
    return batch, ci, q_true, w_true, cl, T


@pytest.mark.slow
def test_recovers_a_known_shape(setup):
    batch, ci, q_true, w_true, cl, T = setup
    data = make_sweep_data(batch, cl, T, jnp.float64)
    c, j = np.array([ci]), np.array([0])
    q0, w0 = geometric_starts(cl, batch, c, j)
    res = jax.vmap(lambda q, w: solve_problem(gather_problem(data, ci, 0, T), q, w, OPTS, N_IT, N_ROUNDS))(
        jnp.array(q0[0]), jnp.array(w0[0])
    )
    best = int(np.argmin(res.solver_objective))
    pb = gather_problem(data, ci, 0, T)
    # the floor is the centre line's chord error (3.97 mm sampling): what the truth itself scores
    truth = solve_problem(pb, jnp.array(q_true), jnp.array(w_true), OPTS, 1, 1)
    assert float(res.solver_objective[best]) <= float(truth.solver_objective) + 1e-4
    assert float(res.solver_objective[best]) < 0.15  # mm^2
    p_fit = problem_points(pb, res.q[best], res.w[best])
    p_true = problem_points(pb, jnp.array(q_true), jnp.array(w_true))
    assert float(jnp.max(jnp.linalg.norm(p_fit - p_true, axis=1)[pb.pmask])) < 1.0
    assert int(res.status[best]) == CONVERGED


def _lanes(setup, n_per=6):
    batch, ci, q_true, w_true, cl, T = setup
    pos = positions(cl, batch.length)
    c = np.concatenate([np.full(min(len(p), n_per), i) for i, p in enumerate(pos)])
    j = np.concatenate([p[:n_per] for p in pos])
    q0, w0 = geometric_starts(cl, batch, c, j)
    return c, j, q0[:, 0], w0[:, 0]


@pytest.mark.slow
def test_constraints_hold_and_status_reported(setup):
    batch, ci, q_true, w_true, cl, T = setup
    data = make_sweep_data(batch, cl, T, jnp.float64)
    c, j, q0, w0 = _lanes(setup)
    q0 = q0.copy()
    q0[1] = np.nan  # one broken lane must not stop the others
    solver = LaneSolver(data, OPTS, T, 16, 2)
    r = solver.solve(c, j, q0, w0, N_IT, N_ROUNDS)
    assert r.status[1] == NON_FINITE
    ok = np.arange(len(c)) != 1
    assert np.all(np.isfinite(r.objective[ok])) and np.all(np.isfinite(r.solver_objective[ok]))
    np.testing.assert_allclose(np.linalg.norm(r.q[ok], axis=1), 1.0, atol=1e-9)  # (5)
    assert np.all(np.abs(r.q[ok]) <= 1 + 1e-12)  # (7)
    kappa = np.linalg.norm(r.w, axis=-1)
    assert np.all(kappa[ok] <= batch.kappa_max[c[ok]] * (1 + 1e-9))  # (8)
    assert np.all(kappa[ok][~batch.actuator_mask[c[ok]]] == 0)
    assert np.all(r.constraint[ok] >= -1e-3)  # (6)


def test_neighbour_starts_are_neighbours():
    c = np.array([0, 0, 0, 1, 1])
    j = np.array([0, 1, 2, 0, 1])
    q = np.arange(5.0)[:, None] * np.ones((1, 4))
    w = np.arange(5.0)[:, None, None] * np.ones((1, 2, 2))
    qn, _ = neighbour_starts(c, j, q, w)
    np.testing.assert_array_equal(qn[:, 0, 0], [0, 0, 1, 3, 3])  # previous (self at the start)
    np.testing.assert_array_equal(qn[:, 1, 0], [1, 2, 2, 4, 4])  # next (self at the end)


@pytest.mark.slow
def test_jit_equals_eager_and_vmap_equals_loop(setup):
    batch, ci, q_true, w_true, cl, T = setup
    data = make_sweep_data(batch, cl, T, jnp.float64)
    c, j, q0, w0 = _lanes(setup, n_per=2)
    # short programs (this test compiles twice), with the point-to-point polish step
    opts = FitOptions(polish_iterations=1)
    batched = jax.jit(lambda *a: solve_chunk(data, *a, opts, T, 1, 1))(c, j, q0, w0)
    one = jax.jit(lambda ci, ji, q, w: solve_problem(gather_problem(data, ci, ji, T), q, w, opts, 1, 1))
    for k in range(len(c)):
        single = one(c[k], j[k], q0[k], w0[k])
        np.testing.assert_allclose(single.objective, batched.objective[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(single.q, batched.q[k], rtol=1e-9, atol=1e-12)
    # eager (op by op, no compilation) equals jit
    with jax.disable_jit():
        eager = solve_problem(
            gather_problem(data, jnp.asarray(c[0]), jnp.asarray(j[0]), T),
            jnp.asarray(q0[0]),
            jnp.asarray(w0[0]),
            opts,
            1,
            1,
        )
    np.testing.assert_allclose(eager.objective, batched.objective[0], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(eager.w, batched.w[0], rtol=1e-7, atol=1e-10)


@pytest.mark.slow
def test_no_recompile_for_a_second_configuration_batch(setup):
    batch, ci, q_true, w_true, cl, T = setup
    others = [
        c
        for c in enumerate_configurations(ComponentsConfig(), DESIGN)
        if c.name in ("mmvif-10-10", "mvmif-90-20", "vmif-10", "mvif-90")
    ]
    opts = FitOptions(polish_iterations=0)
    P = 130  # common padding: both batches share one program
    b1 = pack_designs(list(batch.configurations), DESIGN, n_parts=9, n_actuators=2, n_points=P)
    b2 = pack_designs(others, DESIGN, n_parts=9, n_actuators=2, n_points=P)
    s1 = LaneSolver(make_sweep_data(b1, cl, T, jnp.float64), opts, T, 8, 2)
    s1.compile()
    n = len(_COMPILED)
    s2 = LaneSolver(make_sweep_data(b2, cl, T, jnp.float64), opts, T, 8, 2)
    assert s2.compile() < 0.5 and len(_COMPILED) == n  # the compiled program is reused
    r = s2.solve(np.array([0, 1, 2, 3]), np.zeros(4, int), np.tile([1.0, 0, 0, 0], (4, 1)), np.zeros((4, 2, 2)), 1, 1)
    assert np.all(np.isfinite(r.objective))


@pytest.mark.slow
def test_gradients_of_the_objective_match_finite_differences(setup):
    batch, ci, q_true, w_true, cl, T = setup
    data = make_sweep_data(batch, cl, T, jnp.float64)
    pb = gather_problem(data, ci, 0, T)
    q = jnp.array(q_true)
    w = jnp.array(w_true) * 0.7
    p = problem_points(pb, q, w)
    from jaxcath.fit.reference import problem_correspondences

    corr = problem_correspondences(pb, p, True)

    def F(w_flat, length_scale):
        pb2 = pb._replace(chain=pb.chain._replace(part_length=pb.chain.part_length * length_scale))
        r, _, _ = problem_residuals(pb2, q, w_flat.reshape(2, 2), corr, 0.0, 10.0, True)
        return jnp.sum(r * r)

    x = w.ravel()
    g = jax.grad(F)(x, 1.0)
    h = 1e-7
    fd = np.array([(F(x + h * e, 1.0) - F(x - h * e, 1.0)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)
    # through the design: sensitivity to a uniform scaling of the part lengths
    gl = jax.grad(F, argnums=1)(x, 1.0)
    fdl = (F(x, 1.0 + 1e-6) - F(x, 1.0 - 1e-6)) / 2e-6
    np.testing.assert_allclose(gl, fdl, rtol=1e-4)


@pytest.mark.parametrize("segment", [True, False])
@pytest.mark.slow
def test_chain_rule_jacobian_equals_jacfwd(setup, segment):
    """residuals_and_jacobian (what the solver uses) against jacfwd through the retraction,
    with the eq. (6) penalty active."""
    from jaxcath.catheter.kinematics import quat_retract
    from jaxcath.fit.reference import problem_correspondences, residuals_and_jacobian

    batch, ci, q_true, w_true, cl, T = setup
    data = make_sweep_data(batch, cl, T, jnp.float64)
    for c in range(len(batch.names)):
        pb = gather_problem(data, c, 0, T)
        q = quat_exp(jnp.array([0.25, -0.35, 0.3]))
        w = jnp.array(w_true * 0.8) * pb.amask[:, None].astype(jnp.float64)
        corr = problem_correspondences(pb, problem_points(pb, q, w), segment)
        lam = jnp.array(50.0)  # lam / rho > 1 >= T(z)u0 . d: the penalty residual is active

        def f(d):
            r, _, _ = problem_residuals(pb, quat_retract(q, d[:3]), w + d[3:].reshape(2, 2), corr, lam, 10.0, segment)
            return r

        r, J = residuals_and_jacobian(pb, q, w, corr, lam, 10.0, segment)
        assert float(r[-1]) > 0
        np.testing.assert_allclose(r, f(jnp.zeros(7)), atol=1e-12)
        np.testing.assert_allclose(J, jax.jacfwd(f)(jnp.zeros(7)), atol=1e-9)
