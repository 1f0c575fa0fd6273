"""Kinematics against closed forms; gradients against finite differences in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.catheter.kinematics import (
    arc_position,
    arc_transform,
    chain_frames,
    chain_points,
    matrix_to_quat,
    paper_eta,
    quat_exp,
    quat_mul,
    quat_retract,
    quat_to_matrix,
    rotvec_to_matrix,
    safe_norm,
    safe_sqrt,
    sinc,
)


def _closed_arc(s, kappa, eta):
    d = np.array([0.0, np.cos(eta), np.sin(eta)])
    e1 = np.array([1.0, 0, 0])
    p = np.sin(kappa * s) / kappa * e1 + (1 - np.cos(kappa * s)) / kappa * d
    u = np.cos(kappa * s) * e1 + np.sin(kappa * s) * d
    vv = -np.sin(kappa * s) * e1 + np.cos(kappa * s) * d
    return p, u, vv


@pytest.mark.parametrize("s,kappa,eta", [(30.0, 0.05, 0.3), (90.0, 1 / 17.5, -2.0), (10.0, 0.2, np.pi)])
def test_arc_end_point_and_frame_closed_form(s, kappa, eta):
    w = jnp.array([kappa * np.cos(eta), kappa * np.sin(eta)])
    p, R = arc_transform(jnp.array(s), w)
    p_ref, u_ref, d_ref = _closed_arc(s, kappa, eta)
    np.testing.assert_allclose(p, p_ref, atol=1e-10)
    np.testing.assert_allclose(R[:, 0], u_ref, atol=1e-10)  # tangent
    np.testing.assert_allclose(R @ np.array([0, np.cos(eta), np.sin(eta)]), d_ref, atol=1e-10)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # the binormal (bending plane normal) is unchanged by a planar arc
    b = np.array([0, -np.sin(eta), np.cos(eta)])
    np.testing.assert_allclose(R @ b, b, atol=1e-10)
    np.testing.assert_allclose(arc_position(jnp.array(s), w), p_ref, atol=1e-10)


def test_quarter_circle():
    R = 20.0
    p, rot = arc_transform(jnp.array(np.pi / 2 * R), jnp.array([1 / R, 0.0]))
    np.testing.assert_allclose(p, [R, R, 0], atol=1e-10)
    np.testing.assert_allclose(rot[:, 0], [0, 1, 0], atol=1e-12)


def test_straight_limit():
    p0, R0 = arc_transform(jnp.array(25.0), jnp.zeros(2))
    np.testing.assert_allclose(p0, [25, 0, 0], atol=1e-14)
    np.testing.assert_allclose(R0, np.eye(3), atol=1e-14)
    p1, R1 = arc_transform(jnp.array(25.0), jnp.array([1e-7, -2e-7]))
    np.testing.assert_allclose(p1, p0, atol=1e-4)
    np.testing.assert_allclose(R1, R0, atol=1e-5)


@pytest.mark.slow
def test_gradients_finite_at_zero_curvature_and_match_fd():
    def f(w):
        p, R = arc_transform(jnp.array(40.0), w)
        return jnp.sum(p * jnp.array([0.3, 1.0, -0.7])) + jnp.sum(R * jnp.arange(9.0).reshape(3, 3))

    for w in [jnp.zeros(2), jnp.array([1e-5, 0.0]), jnp.array([0.03, -0.02])]:
        g = jax.grad(f)(w)
        assert np.all(np.isfinite(g))
        h = 1e-6
        fd = [(f(w + h * e) - f(w - h * e)) / (2 * h) for e in np.eye(2)]
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)
    # second derivatives stay finite at zero as well
    assert np.all(np.isfinite(jax.hessian(f)(jnp.zeros(2))))
    assert np.all(np.isfinite(jax.grad(lambda x: safe_norm(x))(jnp.zeros(3))))


def test_gradient_safe_primitives_at_zero_and_with_a_lane_axis():
    """sinc and safe_sqrt (shared by the per-problem and the lane-minor chain): sin(x)/x and
    sqrt(x) away from 0, both sides of sinc's series switch; value and a finite derivative at 0
    (sinc'(0) = 0, safe_sqrt'(0) = 0); elementwise, so a trailing lane axis rides along; and
    safe_norm is safe_sqrt of the squared sum."""
    x = jnp.array([0.0, 1e-9, 0.9e-3, 1.1e-3, 0.5, 2.0, -3.0])
    np.testing.assert_allclose(sinc(x)[1:], np.sin(x[1:]) / x[1:], rtol=1e-15)
    assert float(sinc(jnp.array(0.0))) == 1.0
    d_sinc = jax.vmap(jax.grad(sinc))(x)
    assert np.all(np.isfinite(d_sinc)) and float(d_sinc[0]) == 0.0
    # the closed form cancels near 0 (about 1e-10 relative at x = 1.1e-3)
    np.testing.assert_allclose(d_sinc[3:], (np.cos(x[3:]) * x[3:] - np.sin(x[3:])) / x[3:] ** 2, rtol=1e-9)
    y = jnp.array([0.0, 1e-12, 4.0])
    np.testing.assert_array_equal(safe_sqrt(y), np.sqrt(y))
    d_sqrt = jax.vmap(jax.grad(safe_sqrt))(y)
    assert float(d_sqrt[0]) == 0.0 and float(d_sqrt[2]) == 0.25
    lanes = jnp.stack([x, 2 * x])  # (2, N): elementwise over any shape
    np.testing.assert_array_equal(sinc(lanes)[1], sinc(2 * x))
    v = jnp.array([[3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_array_equal(safe_norm(v), safe_sqrt(jnp.sum(v * v, axis=-1)))
    assert np.all(np.isfinite(jax.grad(lambda v: jnp.sum(safe_norm(v)))(v)))


def test_arc_position_with_a_trailing_axis_equals_per_arc():
    """arc_position takes components first, so with kappa given a trailing (lane) axis rides
    along; it equals the per-arc call and arc_transform's position, also at w = 0."""
    rng = np.random.default_rng(5)
    w = rng.normal(scale=0.05, size=(2, 6))
    w[:, 0] = 0.0
    s = rng.uniform(0.0, 60.0, size=6)
    kappa = jnp.asarray(np.hypot(w[0], w[1]))
    got = arc_position(jnp.asarray(s), jnp.asarray(w), kappa)
    for n in range(6):
        one = arc_position(jnp.asarray(s[n]), jnp.asarray(w[:, n]))
        np.testing.assert_allclose(got[:, n], one, rtol=1e-14, atol=1e-14)
        np.testing.assert_array_equal(one, arc_transform(jnp.asarray(s[n]), jnp.asarray(w[:, n]))[0])


def test_quaternions():
    rng = np.random.default_rng(0)
    for _ in range(5):
        omega = rng.normal(size=3)
        np.testing.assert_allclose(
            quat_to_matrix(quat_exp(jnp.array(omega))), rotvec_to_matrix(jnp.array(omega)), atol=1e-12
        )
        q = quat_exp(jnp.array(rng.normal(size=3)))
        q2 = quat_retract(q, jnp.array(omega))
        assert float(jnp.linalg.norm(q2)) == pytest.approx(1.0) and float(q2[0]) >= 0
        np.testing.assert_allclose(
            quat_to_matrix(q2), quat_to_matrix(q) @ rotvec_to_matrix(jnp.array(omega)), atol=1e-12
        )
        R = np.asarray(quat_to_matrix(quat_mul(q, q2)))
        np.testing.assert_allclose(quat_to_matrix(jnp.array(matrix_to_quat(R))), R, atol=1e-12)


def test_chain_frames_orthonormal_and_continuous():
    lengths = jnp.array([5.0, 40.0, 5.0, 25.0, 5.0, 30.0, 20.0])
    w = jnp.array([[0, 0], [0.03, 0.01], [0, 0], [0, 0], [0, 0], [-0.02, 0.04], [0, 0]], float)
    Rs, ts = chain_frames(jnp.eye(3), jnp.zeros(3), lengths, w)
    for R in Rs:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    # each part starts where the previous ended, tangent-continuous
    for i in range(len(lengths) - 1):
        p, dR = arc_transform(lengths[i], w[i])
        np.testing.assert_allclose(ts[i + 1], ts[i] + Rs[i] @ p, atol=1e-12)
        np.testing.assert_allclose(Rs[i + 1], Rs[i] @ dR, atol=1e-12)


@pytest.mark.slow
def test_chain_points_numpy_twin():
    """chain_points against a brute-force numpy walk along the parts."""
    rng = np.random.default_rng(1)
    lengths = np.array([5.0, 30.0, 5.0, 25.0, 15.0, 20.0])
    act = np.array([-1, 0, -1, -1, -1, -1])
    w = np.array([[0.04, -0.03]])
    q = np.asarray(quat_exp(jnp.array(rng.normal(size=3))))
    origin = rng.normal(size=3) * 10
    parts = np.array([0, 1, 1, 1, 2, 3, 4, 5, 5])
    s = np.array([0.0, 10.0, 20.0, 30.0, 5.0, 12.5, 15.0, 10.0, 20.0])
    got = np.asarray(
        chain_points(
            jnp.array(q),
            jnp.array(origin),
            jnp.array(w),
            jnp.array(lengths),
            jnp.array(act),
            jnp.array(parts),
            jnp.array(s),
        )
    )
    R = np.asarray(quat_to_matrix(jnp.array(q)))
    t = origin.copy()
    want = []
    starts = []
    for i, L in enumerate(lengths):
        starts.append((R.copy(), t.copy()))
        wi = w[act[i]] if act[i] >= 0 else np.zeros(2)
        k = np.hypot(*wi)
        if k > 0:
            p, u, _ = _closed_arc(L, k, np.arctan2(wi[1], wi[0]))
            axis = np.array([0, -wi[1], wi[0]]) / k
            ang = k * L
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            dR = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
        else:
            p, dR = np.array([L, 0, 0]), np.eye(3)
        t = t + R @ p
        R = R @ dR
    for part, si in zip(parts, s):
        R0, t0 = starts[part]
        wi = w[act[part]] if act[part] >= 0 else np.zeros(2)
        k = np.hypot(*wi)
        p = _closed_arc(si, k, np.arctan2(wi[1], wi[0]))[0] if k > 0 else np.array([si, 0, 0])
        want.append(t0 + R0 @ p)
    np.testing.assert_allclose(got, np.array(want), atol=1e-9)


def test_paper_eta_convention():
    # two actuators bending in the same transported direction: the second twist is zero
    w = np.array([[[0.0, 0.05], [0.0, 0.02]]])
    eta = paper_eta(w, np.ones((1, 2), bool))
    np.testing.assert_allclose(eta, [[np.pi / 2, 0.0]])
    w = np.array([[[-0.05, 0.0], [0.03, 0.0]]])
    eta = paper_eta(w, np.array([[True, True]]))
    assert eta[0, 0] == pytest.approx(np.pi) and eta[0, 1] == pytest.approx(np.pi)
    assert np.all((eta > -np.pi) & (eta <= np.pi))
