"""The lane-minor kernels (jaxcath.fit.lane_chain, jaxcath.fit.lanes) against the per-problem
reference (jaxcath.catheter.kinematics, jaxcath.fit.objective, jaxcath.fit), lane by lane, in float64."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.catheter.kinematics import arc_transform, chain_points, quat_retract
from jaxcath.config import ComponentsConfig, DesignConfig
from jaxcath.fit import lane_chain as lc
from jaxcath.fit import lanes as ls
from jaxcath.fit.initial import geometric_starts, positions
from jaxcath.fit.objective import correspondences
from jaxcath.fit.problem import gather_lanes, gather_problem, make_sweep_data, to_lanes, window_size
from jaxcath.fit.reference import problem_residuals, residuals_and_jacobian, solve_problem
from jaxcath.fit.solution import NON_FINITE, FitOptions

DESIGN = DesignConfig()
# two one-actuator and two two-actuator configurations
NAMES = ["mvif-60", "vmif-20", "mmvif-30-20", "mvmif-40-10"]
B = 8


def _centerline():
    """A smooth, non-planar 'aorta' centre line (mm), resampled at 3.97 mm."""
    t = np.linspace(0.0, 260.0, 2000)
    pts = np.stack([t, 30 * np.sin(t / 60), 20 * (1 - np.cos(t / 80))], axis=1)
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    n = int(arc[-1] / 3.97)
    s = np.linspace(0, arc[-1], n + 1)
    return np.stack([np.interp(s, arc, pts[:, k]) for k in range(3)], axis=1)


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _random_bending(rng, kmax):
    """Non-zero bending vectors (n, K, 2) with |w| in [0.2, 0.95] kappa_max (padding slots
    get a non-zero vector too: the chain must ignore them)."""
    n, K = kmax.shape
    ang = rng.uniform(-np.pi, np.pi, size=(n, K))
    scale = np.where(kmax > 0, kmax, 0.05) * rng.uniform(0.2, 0.95, size=(n, K))
    return scale[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)


@pytest.fixture(scope="module")
def env():
    """B = 8 lanes: the four configurations twice, at several aorta positions, with random
    parameters and with starts that follow the window."""
    configs = [c for c in enumerate_configurations(ComponentsConfig(), DESIGN) if c.name in NAMES]
    batch = pack_designs(configs, DESIGN, n_parts=9, n_actuators=2)
    cl = _centerline()
    T = window_size(batch.length.max(), cl)
    data = make_sweep_data(batch, cl, T, jnp.float64)
    pos = positions(cl, batch.length)
    c = np.arange(B) % len(NAMES)
    j = np.array([pos[ci][min(k, len(pos[ci]) - 1)] for k, ci in zip([0, 0, 3, 7, 11, 5, 9, 14], c)])
    pbs = jax.vmap(lambda ci, ji: gather_problem(data, ci, ji, T))(jnp.asarray(c), jnp.asarray(j))
    lanes = to_lanes(pbs)
    rng = np.random.default_rng(1234)
    q_rand = _random_quats(rng, B)
    w_rand = _random_bending(rng, batch.kappa_max[c])
    # "fit" parameters: the geometric (shape) start on even lanes, which follows the window,
    # a random pose on odd lanes, so the eq. (6) term is active on some lanes only
    q0, w0 = geometric_starts(cl, batch, c, j)
    q_fit = np.where((np.arange(B) % 2 == 0)[:, None], q0[:, 0], q_rand)
    w_fit = np.where((np.arange(B) % 2 == 0)[:, None, None], w0[:, 0], w_rand)
    w_fit = np.where(batch.actuator_mask[c][..., None], w_fit, 0.0)
    return dict(
        batch=batch,
        cl=cl,
        T=T,
        data=data,
        c=c,
        j=j,
        pbs=pbs,
        lanes=lanes,
        q_rand=q_rand,
        w_rand=w_rand,
        q_fit=q_fit,
        w_fit=w_fit,
        q_starts=q0,
        w_starts=w0,
    )


@pytest.mark.slow
def test_gather_lanes_equals_to_lanes_of_gather_problem(env):
    """fit.gather_lanes (what the sweep runs) is to_lanes(vmap(gather_problem)), jitted and
    eager, including windows that reach the padded end of the centre line: integer and mask
    fields exactly, coordinates to the last bit (the direction's norm sums in another order)."""
    T, data = env["T"], env["data"]
    c = jnp.asarray(np.r_[env["c"], [0, 3]], jnp.int32)
    j = jnp.asarray(np.r_[env["j"], [len(env["cl"]) - 2, 0]], jnp.int32)
    ref = to_lanes(jax.vmap(lambda ci, ji: gather_problem(data, ci, ji, T))(c, j))
    for got in (gather_lanes(data, c, j, T), jax.jit(gather_lanes, static_argnums=3)(data, c, j, T)):
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
            assert a.shape == b.shape and a.dtype == b.dtype
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15, atol=0)


#: Reference programs only: LLVM optimisation off cuts their compile time by a third; it changes
#: their results in the last bits only (about 1e-13 relative here), far inside the tolerances.
#: The lane kernels under test compile with the default options, as shipped.
_REF_OPTS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


@jax.jit
def _lane_points_j(lanes, q, w):
    return lc.points(q, lanes.origin, w, lanes.chain)


@jax.jit
def _lane_pj(lanes, q, w):
    return lc.points_and_jacobian(q, lanes.origin, w, lanes.chain)


@partial(jax.jit, compiler_options=_REF_OPTS)
def _ref_points_j(pbs, q, w):
    return jax.vmap(chain_points)(q, pbs.origin, w, *pbs.chain)


@partial(jax.jit, compiler_options=_REF_OPTS)
def _ref_jacobian_j(pbs, q, w):
    K = w.shape[1]

    def one(q1, w1, origin, pl, pa, sp, ss):
        f = lambda d: chain_points(quat_retract(q1, d[:3]), origin, w1 + d[3:].reshape(K, 2), pl, pa, sp, ss)
        return jax.jacfwd(f)(jnp.zeros(3 + 2 * K, w1.dtype))

    return jax.vmap(one)(q, w, pbs.origin, *pbs.chain)


_retract_j = jax.jit(ls.retract)


def _ref_points(pbs, q, w):
    """(B, P, 3) reference points of (B, 4) quaternions and (B, K, 2) bending vectors."""
    return _ref_points_j(pbs, jnp.asarray(q), jnp.asarray(w))


def _lane_points(lanes, q, w):
    """(3, P, B) lane points of (B, 4) quaternions and (B, K, 2) bending vectors."""
    return _lane_points_j(lanes, jnp.asarray(q).T, jnp.moveaxis(jnp.asarray(w), 0, -1))


def _ref_jacobian(pbs, q, w):
    """(B, P, 3, nd) jacfwd of the reference chain through the retraction, at d = 0."""
    return _ref_jacobian_j(pbs, jnp.asarray(q), jnp.asarray(w))


# ----------------------------------------------------------------------------- 1. the chain


@pytest.mark.slow
def test_points_equal_vmapped_chain_points(env):
    """lane_chain.points equals vmap(kinematics.chain_points) lane by lane (random q, w)."""
    pbs, lanes = env["pbs"], env["lanes"]
    for q, w in [(env["q_rand"], env["w_rand"]), (env["q_fit"], env["w_fit"])]:
        ref = _ref_points(pbs, q, w)
        got = jnp.transpose(_lane_points(lanes, q, w), (2, 1, 0))
        assert got.shape == ref.shape
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


@jax.jit
def _arcs_j(s, w):
    """Lane arc positions and rotations of s (N,), w (2, N), and the reference arc_transform."""
    p_ref, R_ref = jax.vmap(arc_transform)(s, w.T)
    return lc.arc_position(s, w), lc.arc_rotation(s, w), p_ref, R_ref


@jax.jit
def _arc_jac_j(s, w):
    """jacfwd with respect to w (2,) of the lane arc and of kinematics.arc_transform at scalar s."""
    ref = jax.jacfwd(lambda v: arc_transform(s, v))(w)
    got = jax.jacfwd(lambda v: (lc.arc_position(s, v), lc.arc_rotation(s, v)))(w)
    return got, ref


def test_arc_transform_equals_reference_including_zero_curvature():
    """lane_chain.arc_position / arc_rotation equal kinematics.arc_transform, also at w = 0
    exactly, at |w| = 1e-9 and around the sinc series switch, and are orthonormal."""
    rng = np.random.default_rng(7)
    ang = rng.uniform(-np.pi, np.pi, 12)
    kappa = np.r_[0.0, 0.0, 1e-9, 1e-9, 1e-6, 1e-4, 0.01, 0.05, 0.1, 0.2, 0.3, 0.5]
    w = kappa * np.stack([np.cos(ang), np.sin(ang)])  # (2, N)
    s = np.r_[10.0, 0.0, 20.0, 130.0, 50.0, 9.99, 10.01, 30.0, 20.0, 15.0, 10.0, 12.0]
    p, R, p_ref, R_ref = _arcs_j(jnp.asarray(s), jnp.asarray(w))
    np.testing.assert_allclose(p.T, p_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jnp.moveaxis(R, -1, 0), R_ref, rtol=1e-12, atol=1e-12)
    # exactly straight at w = 0, and continuous: |w| = 1e-9 differs by O(|w| s^2)
    np.testing.assert_array_equal(p[:, 0], [s[0], 0.0, 0.0])
    np.testing.assert_array_equal(R[..., 0], np.eye(3))
    assert np.max(np.abs(p[:, 3] - np.array([s[3], 0, 0]))) < 1e-9 * s[3] ** 2
    assert np.max(np.abs(R[..., 3] - np.eye(3))) < 1e-9 * s[3] * 1.01
    RtR = jnp.einsum("kin,kjn->ijn", R, R)
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3)[..., None], RtR.shape), atol=1e-14)


@pytest.mark.parametrize("w", [(1e-9, -0.5e-9), (0.0, 0.0)], ids=["tiny", "zero"])
def test_arc_derivatives_finite_and_equal_at_zero_curvature(w):
    """jacfwd of lane_chain.arc_position / arc_rotation with respect to w equals the
    reference's (finite) derivative at |w| = 1e-9 and at w = 0 exactly."""
    (got_p, got_R), (ref_p, ref_R) = _arc_jac_j(jnp.asarray(20.0), jnp.asarray(w))
    assert np.all(np.isfinite(ref_p)) and np.all(np.isfinite(ref_R))
    np.testing.assert_allclose(got_p, ref_p, rtol=1e-9, atol=1e-9, err_msg=f"d arc_position / dw at w={w}")
    np.testing.assert_allclose(got_R, ref_R, rtol=1e-9, atol=1e-9, err_msg=f"d arc_rotation / dw at w={w}")


# ----------------------------------------------------------------------------- 2. Jacobian


@pytest.mark.slow
def test_points_and_jacobian_equal_jacfwd(env):
    """lane_chain.points_and_jacobian: same points as points, Jacobian (3+2K, 3, P, B) equal
    to jacfwd of chain_points through quat_retract at d = 0 (random non-zero q, w)."""
    pbs, lanes = env["pbs"], env["lanes"]
    for q, w in [(env["q_rand"], env["w_rand"]), (env["q_fit"], env["w_fit"])]:
        p, J = _lane_pj(lanes, jnp.asarray(q).T, jnp.moveaxis(jnp.asarray(w), 0, -1))
        np.testing.assert_allclose(p, _lane_points(lanes, q, w), rtol=1e-12, atol=1e-12)
        ref = _ref_jacobian(pbs, q, w)  # (B, P, 3, nd)
        got = jnp.transpose(J, (3, 2, 1, 0))
        assert got.shape == ref.shape == (B, pbs.chain.sample_s.shape[1], 3, 7)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_points_and_jacobian_match_finite_differences(env):
    """The lane Jacobian against central finite differences (h = 1e-6) of lane_chain.points
    through the retraction, every lane at once (each lane its own problem)."""
    lanes = env["lanes"]
    q = jnp.asarray(env["q_rand"]).T
    w = jnp.moveaxis(jnp.asarray(env["w_rand"]), 0, -1)
    _, J = _lane_pj(lanes, q, w)
    J = np.asarray(J)  # (nd, 3, P, B)

    def f(d):
        qd = _retract_j(q, jnp.broadcast_to(jnp.asarray(d[:3])[:, None], (3, B)))
        return np.asarray(_lane_points_j(lanes, qd, w + jnp.asarray(d[3:]).reshape(2, 2, 1)))

    h = 1e-6
    fd = np.stack([(f(h * e) - f(-h * e)) / (2 * h) for e in np.eye(7)], axis=0)
    # truncation O(h^2) and round-off O(eps |p| / h): about 6e-10 of each column's size (1e1..1e4)
    scale = np.max(np.abs(J), axis=(1, 2), keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)  # padding actuator slots: zero columns
    np.testing.assert_array_less(np.max(np.abs(J - fd) / scale, axis=(1, 2)), 1e-8)


@pytest.mark.parametrize("size", [1e-9, 0.0], ids=["tiny", "straight"])
@pytest.mark.slow
def test_points_and_jacobian_finite_on_a_straight_lane(env, size):
    """Lanes with |w| = 1e-9 or w = 0 (straight, as the chord start) get a finite Jacobian
    equal to jacfwd of the reference chain."""
    pbs, lanes = env["pbs"], env["lanes"]
    q = env["q_rand"]
    w = np.array(env["w_rand"])
    tiny = size * np.array([0.6, -0.8])
    w[0] = tiny  # one-actuator lane, actuator (and padding slot) straight
    w[2] = tiny  # two-actuator lane, both actuators straight
    w[3, 1] = tiny  # two-actuator lane, distal actuator straight
    p, J = _lane_pj(lanes, jnp.asarray(q).T, jnp.moveaxis(jnp.asarray(w), 0, -1))
    np.testing.assert_allclose(jnp.transpose(p, (2, 1, 0)), _ref_points(pbs, q, w), rtol=1e-9, atol=1e-9)
    got = np.asarray(jnp.transpose(J, (3, 2, 1, 0)))
    bad = {
        int(b): sorted({int(x) for x in np.nonzero(~np.isfinite(got[b]))[2]})
        for b in np.unique(np.nonzero(~np.isfinite(got))[0])
    }
    assert not bad, f"non-finite Jacobian columns per lane: {bad}"
    np.testing.assert_allclose(got, _ref_jacobian(pbs, q, w), rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- 3. correspondences


@jax.jit
def _corr_j(lanes, pbs, p):
    """Lane nearest and correspondences (both modes) and the reference's, from p (3, P, B)."""
    pl = jnp.transpose(p, (2, 1, 0))
    ref = lambda seg: jax.vmap(lambda x, xm, y, ym: correspondences(x, xm, y, ym, seg))(
        pl, pbs.pmask, pbs.window, pbs.qmask
    )
    return dict(
        nearest=ls.nearest(p, lanes.pmask, lanes.window, lanes.qmask),
        lane={s: ls.correspondences(lanes, p, s) for s in (True, False)},
        ref={s: ref(s) for s in (True, False)},
    )


@pytest.fixture(scope="module")
def corr(env):
    out = {}
    for key, (q, w) in {"fit": (env["q_fit"], env["w_fit"]), "rand": (env["q_rand"], env["w_rand"])}.items():
        p = _lane_points(env["lanes"], q, w)
        out[key] = dict(p=p, **_corr_j(env["lanes"], env["pbs"], p))
    return out


def test_nearest_equals_argmin_reference(env, corr):
    """lane_solver.nearest: indices equal objective.correspondences(segment=False) and minimum
    squared distances equal the masked brute-force minimum, on real entries."""
    pbs = env["pbs"]
    for key in ("fit", "rand"):
        p, (a_p, a_q, m_p, m_q) = corr[key]["p"], corr[key]["nearest"]
        ref_p, ref_q = corr[key]["ref"][False]
        pl = np.asarray(jnp.transpose(p, (2, 1, 0)))
        for b in range(B):
            pm, qm = np.asarray(pbs.pmask[b]), np.asarray(pbs.qmask[b])
            np.testing.assert_array_equal(np.asarray(a_p[:, b])[pm], np.asarray(ref_p[b])[pm])
            np.testing.assert_array_equal(np.asarray(a_q[:, b])[qm], np.asarray(ref_q[b])[qm])
            d2 = np.sum((pl[b][:, None] - np.asarray(pbs.window[b])[None]) ** 2, axis=-1)
            d2 = np.where(pm[:, None] & qm[None], d2, np.inf)
            np.testing.assert_allclose(np.asarray(m_p[:, b])[pm], d2.min(axis=1)[pm], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(np.asarray(m_q[:, b])[qm], d2.min(axis=0)[qm], rtol=1e-12, atol=1e-9)
    # not degenerate: on the shape-start lanes the catheter follows its window
    assert len(np.unique(np.asarray(corr["fit"]["nearest"][0])[:, 0])) > 5


@pytest.mark.parametrize("segment", [True, False])
def test_correspondences_equal_reference(env, corr, segment):
    """lane_solver.correspondences equals objective.correspondences per lane on real entries."""
    pm, qm = np.asarray(env["pbs"].pmask), np.asarray(env["pbs"].qmask)
    for key in ("fit", "rand"):
        got_p, got_q = corr[key]["lane"][segment]
        ref_p, ref_q = corr[key]["ref"][segment]
        np.testing.assert_array_equal(np.asarray(got_p).T[pm], np.asarray(ref_p)[pm])
        np.testing.assert_array_equal(np.asarray(got_q).T[qm], np.asarray(ref_q)[qm])


# ----------------------------------------------------------------------------- 4. normal equations


@partial(jax.jit, static_argnums=(6,))
def _lane_ne_j(lanes, q, w, corr, lam, rho, segment):
    return ls.normal_equations(lanes, q, w, corr, lam, rho, segment), ls.cost(lanes, q, w, corr, lam, rho, segment)


@partial(jax.jit, static_argnums=(6,), compiler_options=_REF_OPTS)
def _ref_ne_j(pbs, q, w, corr, lam, rho, segment):
    r, J = jax.vmap(residuals_and_jacobian, in_axes=(0, 0, 0, 0, None, None, None))(pbs, q, w, corr, lam, rho, segment)
    rr, _, _ = jax.vmap(problem_residuals, in_axes=(0, 0, 0, 0, None, None, None))(pbs, q, w, corr, lam, rho, segment)
    return r, J, rr


@pytest.mark.parametrize("segment", [True, False])
@pytest.mark.slow
def test_normal_equations_and_cost_equal_reference(env, corr, segment):
    """lane_solver.normal_equations gives J^T J, J^T r, r.r of fit.residuals_and_jacobian and
    lane_solver.cost gives sum(r**2) of fit.problem_residuals, with lam = 0 and with the eq. (6)
    term active on some lanes only (lam = 5, rho = 10)."""
    pbs, lanes = env["pbs"], env["lanes"]
    q, w = jnp.asarray(env["q_fit"]), jnp.asarray(env["w_fit"])
    c_ref = corr["fit"]["ref"][segment]
    c_lane = (c_ref[0].T, c_ref[1].T)
    qL, wL = q.T, jnp.moveaxis(w, 0, -1)
    rho = jnp.asarray(10.0)
    cval = np.asarray(ls.constraint(lanes, qL))
    for lam_v in [0.0, 5.0]:
        (H, g, f), cost = _lane_ne_j(lanes, qL, wL, c_lane, jnp.full((B,), lam_v), rho, segment)
        r, J, rr = _ref_ne_j(pbs, q, w, c_ref, jnp.asarray(lam_v), rho, segment)
        if lam_v > 0:
            active = lam_v / 10.0 - cval > 0
            assert active.any() and (~active).any(), cval
            np.testing.assert_array_equal(np.asarray(r[:, -1]) > 0, active)
        np.testing.assert_allclose(jnp.moveaxis(H, -1, 0), jnp.einsum("bni,bnj->bij", J, J), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(g.T, jnp.einsum("bni,bn->bi", J, r), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(f, jnp.sum(r * r, axis=1), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(cost, jnp.sum(rr * rr, axis=1), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("segment", [True, False])
def test_traced_mode_equals_static_mode(env, corr, segment):
    """With the distance mode a traced flag (loop.solve's one step for the rounds and the
    polish), correspondences, normal equations and cost equal the static mode's."""
    lanes = env["lanes"]
    qL, wL = jnp.asarray(env["q_fit"]).T, jnp.moveaxis(jnp.asarray(env["w_fit"]), 0, -1)
    p, c = corr["fit"]["p"], corr["fit"]["lane"][segment]
    lam, rho = jnp.full((B,), 5.0), jnp.asarray(10.0)

    def kernels(seg):
        return (
            ls.correspondences(lanes, p, seg, keep_nearest=True),
            ls.normal_equations(lanes, qL, wL, c, lam, rho, seg),
            ls.cost(lanes, qL, wL, c, lam, rho, seg),
        )

    static, traced = jax.jit(lambda: kernels(segment))(), jax.jit(kernels)(jnp.asarray(segment))
    for a, b in zip(jax.tree_util.tree_leaves(static), jax.tree_util.tree_leaves(traced), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- 5. Cholesky


def test_cholesky_solve_equals_numpy_and_nan_when_indefinite():
    """lane_solver.cholesky_solve equals np.linalg.solve on random SPD 7x7 systems batched on the
    last axis, and gives NaN (no exception) for an indefinite matrix, other lanes unaffected."""
    rng = np.random.default_rng(3)
    n, nb = 7, 10
    M = rng.normal(size=(nb, n, n))
    A = M @ np.transpose(M, (0, 2, 1)) + 0.1 * np.eye(n)
    A[1] *= 1e4  # scaling does not matter
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A[4] = Q @ np.diag([3.0, 2.0, 1.0, -0.5, 1.0, 2.0, 4.0]) @ Q.T  # indefinite
    b = rng.normal(size=(nb, n))
    x = np.asarray(jax.jit(ls.cholesky_solve)(jnp.asarray(np.moveaxis(A, 0, -1)), jnp.asarray(b.T))).T
    ok = np.arange(nb) != 4
    np.testing.assert_allclose(x[ok], np.linalg.solve(A[ok], b[ok][..., None])[..., 0], rtol=1e-9, atol=1e-9)
    assert np.all(np.isnan(x[4]))


# ----------------------------------------------------------------------------- 6. the solver

OPTS1 = FitOptions(segment=False, polish_iterations=0)  # and 1 LM step in 1 round


@pytest.fixture(scope="module")
def solvers(env):
    """jit(solve_lanes) on the batch, and jit(solve_problem) run lane by lane."""
    lanes, pbs = env["lanes"], env["pbs"]
    lane = jax.jit(lambda q0, w0: ls.solve_lanes(lanes, q0.T, jnp.moveaxis(w0, 0, -1), OPTS1, 1, 1))
    one = jax.jit(lambda pb, q0, w0: solve_problem(pb, q0, w0, OPTS1, 1, 1), compiler_options=_REF_OPTS)
    rows = [jax.tree_util.tree_map(lambda x: x[b], pbs) for b in range(B)]

    def ref(q0, w0):
        res = [one(rows[b], q0[b], w0[b]) for b in range(B)]
        return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *res)

    return lane, ref


def _assert_results_equal(got, ref, lanes_idx):
    for name in ("objective", "solver_objective", "constraint", "q", "w"):
        np.testing.assert_allclose(
            np.asarray(getattr(got, name))[lanes_idx],
            np.asarray(getattr(ref, name))[lanes_idx],
            rtol=1e-9,
            atol=1e-9,
            err_msg=name,
        )
    for name in ("status", "accepted"):
        np.testing.assert_array_equal(
            np.asarray(getattr(got, name))[lanes_idx], np.asarray(getattr(ref, name))[lanes_idx], err_msg=name
        )


@pytest.mark.slow
def test_solve_lanes_equals_solve_problem_point_residuals(env, solvers):
    """jit(solve_lanes) equals solve_problem per lane (objective, q, w, status, ...) with
    segment=False, one iteration in one round; a NaN start gives NON_FINITE on its lane only."""
    lane, ref = solvers
    q0, w0 = jnp.asarray(env["q_fit"]), jnp.asarray(env["w_fit"])
    got, want = lane(q0, w0), ref(q0, w0)
    every = np.arange(B)
    _assert_results_equal(got, want, every)
    assert np.all(np.asarray(got.accepted) >= 0) and np.any(np.asarray(got.accepted) > 0)
    # one broken lane: a result, not an exception; the other lanes do not change
    qn = q0.at[1].set(jnp.nan)
    got_n, want_n = lane(qn, w0), ref(qn, w0)
    assert int(got_n.status[1]) == NON_FINITE == int(want_n.status[1])
    others = every != 1
    _assert_results_equal(got_n, got, others)
    _assert_results_equal(got_n, want_n, others)


@pytest.mark.slow
def test_solve_lanes_equals_solve_problem_from_straight_starts(env, solvers):
    """jit(solve_lanes) equals solve_problem per lane from the chord start (w0 = 0, straight),
    the start kind 2 that every sweep uses."""
    lane, ref = solvers
    q0, w0 = jnp.asarray(env["q_starts"][:, 2]), jnp.asarray(env["w_starts"][:, 2])
    assert np.all(np.asarray(w0) == 0)
    got, want = lane(q0, w0), ref(q0, w0)
    assert np.any(np.asarray(want.accepted) > 0)
    _assert_results_equal(got, want, np.arange(B))
