"""Implicit differentiation through a fitted problem (issue 13): closed-form motions, a long
unrolled solve, central finite differences, an active bound, jit == eager, vmap == loop, and
``check_grads`` on the reduced objective. All in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.catheter.kinematics import hat, quat_exp
from jaxcath.config import ComponentsConfig, DesignConfig
from jaxcath.fit.implicit import implicit_solution, reduced_objective
from jaxcath.fit.initial import geometric_starts
from jaxcath.fit.objective import correspondences
from jaxcath.fit.problem import gather_problem, make_sweep_data, window_size
from jaxcath.fit.reference import problem_points, solve_problem
from jaxcath.fit.solution import FitOptions

pytestmark = pytest.mark.slow  # compiles the solver and its implicit derivative in float64

OPTS = FitOptions(polish_iterations=0)
DESIGN = DesignConfig()
NAMES = ("mvmif-40-10", "vmif-20")


@pytest.fixture(scope="module")
def setup():
    from jaxcath.anatomy.builtin import builtin_aorta

    cl = builtin_aorta().centerline
    configs = [c for c in enumerate_configurations(ComponentsConfig(), DESIGN) if c.name in NAMES]
    batch = pack_designs(configs, DESIGN, n_parts=9, n_actuators=2)
    T = window_size(batch.length.max() + 20, cl)
    data = make_sweep_data(batch, cl, T, jnp.float64)
    solve = jax.jit(lambda pb, q, w, it, ro: solve_problem(pb, q, w, OPTS, it, ro))
    fits = {}
    for name in NAMES:
        ci = [c.name for c in configs].index(name)
        pb = gather_problem(data, ci, 60, T)
        qs, ws = geometric_starts(cl, batch, np.array([ci]), np.array([60]))
        runs = [solve(pb, jnp.array(qs[0][k]), jnp.array(ws[0][k]), 60, 6) for k in range(len(qs[0]))]
        r = min(runs, key=lambda x: float(x.solver_objective))
        fits[name] = (ci, pb, solve(pb, r.q, r.w, 200, 10))  # converged tightly
    return batch, fits, solve


def _length_tangent(batch, ci, pb, k=0):
    """Tangent of the problem's geometry for actuator k (proximal first) 1 mm longer: its part,
    the samples in it (at fixed fractions), and kappa_max = 2 pi / (L + delta)."""
    part = int(np.flatnonzero(batch.part_actuator[ci] == k)[0])
    zeros = jax.tree_util.tree_map(
        lambda x: jnp.zeros_like(x) if jnp.issubdtype(x.dtype, jnp.floating) else np.zeros(x.shape, jax.dtypes.float0),
        pb,
    )
    dpl = np.zeros(pb.chain.part_length.shape)
    dpl[part] = 1.0
    frac = np.where(
        np.asarray(pb.chain.sample_part) == part, np.asarray(pb.chain.sample_s) / batch.part_length[ci, part], 0.0
    )
    dk = np.zeros(pb.kappa_max.shape)
    dk[k] = -2 * np.pi / (batch.actuator_length[ci, k] + DESIGN.delta_mm) ** 2
    chain = zeros.chain._replace(part_length=jnp.array(dpl), sample_s=jnp.array(frac))
    return zeros._replace(chain=chain, kappa_max=jnp.array(dk)), zeros


def _points_tangent_eager(pb, tangent, q, w):
    f = lambda p: problem_points(p, *implicit_solution(p, q, w, OPTS.rho, OPTS.segment))  # noqa: E731
    return jax.jvp(f, (pb,), (tangent,))[1]


# compiled once: run eagerly, every primitive of the tangent rule compiles on its own, and a long
# test process then runs out of memory maps for LLVM's sections
_points_tangent = jax.jit(_points_tangent_eager)


def test_rigid_motion_of_the_anatomy_moves_the_catheter_with_it(setup):
    """Translate and rotate the aorta window (with its origin and direction) about the origin:
    the fitted catheter moves rigidly with it, so its points' tangent is v + omega x (p - o)."""
    _, fits, _ = setup
    ci, pb, r = fits["mvmif-40-10"]
    _, zeros = _length_tangent(setup[0], ci, pb)
    v, om = jnp.array([0.3, -0.2, 0.5]), jnp.array([0.01, 0.02, -0.015])
    o = pb.origin
    t = zeros._replace(origin=v, direction=jnp.cross(om, pb.direction), window=v + jnp.cross(om, pb.window - o))
    dp = _points_tangent(pb, t, r.q, r.w)
    p = problem_points(pb, r.q, r.w)
    want = v + jnp.cross(om, p - o)
    m = np.asarray(pb.pmask)
    np.testing.assert_allclose(np.asarray(dp)[m], np.asarray(want)[m], atol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_against_central_finite_differences_of_the_solver(setup, name):
    batch, fits, solve = setup
    ci, pb, r = fits[name]
    t, _ = _length_tangent(batch, ci, pb)
    dp = np.asarray(_points_tangent(pb, t, r.q, r.w))
    h = 0.2  # the solver's own convergence noise dominates below ~0.05 mm
    ends = []
    for sgn in (1.0, -1.0):
        chain = pb.chain._replace(
            part_length=pb.chain.part_length + sgn * h * t.chain.part_length,
            sample_s=pb.chain.sample_s + sgn * h * t.chain.sample_s,
        )
        pb2 = pb._replace(
            chain=chain,
            kappa_max=pb.kappa_max + sgn * h * t.kappa_max,
        )
        r2 = solve(pb2, r.q, r.w, 400, 10)
        ends.append(np.asarray(problem_points(pb2, r2.q, r2.w)))
    fd = (ends[0] - ends[1]) / (2 * h)
    m = np.asarray(pb.pmask)
    err = np.linalg.norm(fd[m] - dp[m], axis=1).max()
    assert err < 0.1 * np.linalg.norm(dp[m], axis=1).max(), err  # measured 0.5% and 7%


def test_against_a_long_unrolled_solve(setup):
    """Forward-mode differentiation through a long solve (the fixed-iteration method itself,
    200 steps from a perturbed start, so that the steps that converge it are in the tape) gives
    the same catheter tangent as the implicit rule. (From the converged point itself every step
    is rejected and the unrolled tangent is that of the start: zero.)"""
    batch, fits, _ = setup
    ci, pb, r = fits["vmif-20"]
    t, _ = _length_tangent(batch, ci, pb)
    q0 = _quat_mul_exp(r.q, jnp.array([0.02, -0.03, 0.01]))
    w0 = r.w * 0.8

    def unrolled(p):
        s = solve_problem(p, q0, w0, OPTS, 100, 2)
        return problem_points(p, s.q, s.w)

    _, dp_unrolled = jax.jit(lambda p, tt: jax.jvp(unrolled, (p,), (tt,)))(pb, t)
    dp = _points_tangent(pb, t, r.q, r.w)
    m = np.asarray(pb.pmask)
    np.testing.assert_allclose(np.asarray(dp)[m], np.asarray(dp_unrolled)[m], atol=2e-3 * float(jnp.abs(dp).max()))


def test_an_active_bound_follows_kappa_max(setup):
    """With kappa_max cut below the fitted curvature, the projected solution sits on the bound
    of eq. (8); its magnitude's tangent is then kappa_max's own, and the angle still moves."""
    batch, fits, solve = setup
    ci, pb, r = fits["vmif-20"]
    kap = float(jnp.linalg.norm(r.w[0]))
    pb_b = pb._replace(kappa_max=pb.kappa_max.at[0].set(0.5 * kap))
    rb = solve(pb_b, r.q, r.w, 200, 10)
    assert float(jnp.linalg.norm(rb.w[0])) == pytest.approx(0.5 * kap, rel=1e-9)
    t, _ = _length_tangent(batch, ci, pb_b)
    (_, w), (_, w_dot) = jax.jit(
        lambda pp, tt: jax.jvp(lambda p: implicit_solution(p, rb.q, rb.w, OPTS.rho, True), (pp,), (tt,))
    )(pb_b, t)
    radial = float(w[0] @ w_dot[0] / jnp.linalg.norm(w[0]))
    assert radial == pytest.approx(float(t.kappa_max[0]), rel=1e-9)


def test_jit_equals_eager_and_vmap_equals_loop(setup):
    batch, fits, _ = setup
    items = [(fits[n][1], fits[n][2], _length_tangent(batch, fits[n][0], fits[n][1])[0]) for n in NAMES]
    ci, pb, r = fits["vmif-20"]
    # eager against jit on the tangent rule's kernel (the whole rule run op by op takes a minute)
    corr = correspondences(problem_points(pb, r.q, r.w), pb.pmask, pb.window, pb.qmask, True)
    g = lambda z: jax.grad(reduced_objective, argnums=4)(pb, r.q, r.w, corr, z, OPTS.rho, True)  # noqa: E731
    z = jnp.full(7, 1e-3)
    np.testing.assert_allclose(np.asarray(jax.jit(g)(z)), np.asarray(g(z)), rtol=1e-10, atol=1e-13)
    loop = [np.asarray(_points_tangent(pb, t, r.q, r.w)) for pb, r, t in items]
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    pbs = stack([i[0] for i in items])
    dpl, dss = (jnp.stack([getattr(i[2].chain, f) for i in items]) for f in ("part_length", "sample_s"))
    dk = jnp.stack([i[2].kappa_max for i in items])
    qs, ws = jnp.stack([i[1].q for i in items]), jnp.stack([i[1].w for i in items])

    def one(pb, a, b, c, q, w):  # the tangent built per lane: float0 leaves do not batch
        zeros = jax.tree_util.tree_map(
            lambda x: (
                jnp.zeros_like(x) if jnp.issubdtype(x.dtype, jnp.floating) else np.zeros(x.shape, jax.dtypes.float0)
            ),
            pb,
        )
        return _points_tangent_eager(
            pb, zeros._replace(chain=zeros.chain._replace(part_length=a, sample_s=b), kappa_max=c), q, w
        )

    vm = np.asarray(jax.jit(jax.vmap(one))(pbs, dpl, dss, dk, qs, ws))
    np.testing.assert_allclose(vm, np.stack(loop), rtol=1e-10, atol=1e-12)


def test_reduced_objective_gradients(setup):
    _, fits, _ = setup
    ci, pb, r = fits["mvmif-40-10"]
    corr = correspondences(problem_points(pb, r.q, r.w), pb.pmask, pb.window, pb.qmask, True)
    z = jnp.array([0.01, -0.02, 0.005, 1e-3, -2e-3, 5e-4, 1e-3])
    f = jax.jit(lambda z: reduced_objective(pb, r.q, r.w, corr, z, OPTS.rho, True))
    # order 1: a projection clipped at a segment end (t = 0 or 1) is a kink of the second derivative
    check_grads(f, (z,), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5, rtol=1e-5)
    # the reduced gradient vanishes at the converged solution
    g = jax.grad(f)(jnp.zeros(7))
    assert float(jnp.abs(g).max()) < 1e-5


def test_the_rotation_manifold_is_the_solvers(setup):
    """The reduced coordinates' rotation is the solver's retraction: a body-frame increment
    omega moves the points by -R hat(x) omega to first order (x in the catheter's frame)."""
    _, fits, _ = setup
    _, pb, r = fits["vmif-20"]
    from jaxcath.fit.implicit import reduced_coordinates

    om = jnp.array([1e-3, -2e-3, 1.5e-3])
    dq = jax.jvp(
        lambda z: reduced_coordinates(pb, r.q, r.w, z)[0], (jnp.zeros(7),), (jnp.concatenate([om, jnp.zeros(4)]),)
    )[1]
    q_ref = jnp.array([r.q[0], r.q[1], r.q[2], r.q[3]])
    expect = jax.jvp(lambda o: _quat_mul_exp(q_ref, o), (jnp.zeros(3),), (om,))[1]
    np.testing.assert_allclose(np.asarray(dq), np.asarray(expect), atol=1e-12)
    assert hat(om).shape == (3, 3)


def _quat_mul_exp(q, om):
    from jaxcath.catheter.kinematics import quat_mul

    out = quat_mul(q, quat_exp(om))
    return out / jnp.linalg.norm(out)
