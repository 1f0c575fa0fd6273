"""The catheter stage's set-up (jaxcath.study.mechanics) and the push-in warm start (contact.advance)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.catheter.design import KIND_INDEX, make_configuration, pack_designs
from jaxcath.catheter.kinematics import matrix_to_quat
from jaxcath.config import ComponentsConfig, DesignConfig
from jaxcath.fit.initial import bishop_frames
from jaxcath.mechanics.contact import advance, solve_in_wall, wall_from_grid
from jaxcath.mechanics.rod import RodShape, node_arc_length, straight, uniform_rod
from jaxcath.polyline import arc_length
from jaxcath.study.mechanics import RodModel, catheter_rods, position_steps


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def batch():
    comps = ComponentsConfig()
    confs = [make_configuration(1, (20.0,), (), comps), make_configuration(2, (30.0,), (10.0,), comps)]
    return pack_designs(confs, DesignConfig(), n_actuators=2)


def test_catheter_edges_take_the_part_under_their_midpoint():
    b = batch()
    model = RodModel(shaft_edges=4, catheter_edges=40)
    rods = catheter_rods(b, model)
    for c in range(2):
        h = b.length[c] / 40
        ends = np.cumsum(np.where(b.part_mask[c], b.part_length[c], 0.0))
        for e in range(40):
            part = np.searchsorted(ends, (e + 0.5) * h, side="right")
            kind = b.part_kind[c, part]
            EI = rods.EI[c, 4 + e]
            if kind == KIND_INDEX["actuator"]:
                assert EI == model.actuator_EI_Nmm2 and rods.actuator[c, 4 + e] == b.part_actuator[c, part]
            else:
                assert rods.actuator[c, 4 + e] == -1 and EI in (model.component_EI_Nmm2, model.shaft_EI_Nmm2)
            assert rods.radius[c, 4 + e] == b.part_radius[c, part]
        assert np.all(rods.EI[c, :4] == model.shaft_EI_Nmm2) and np.all(rods.actuator[c, :4] == -1)
        # every actuator of the configuration has edges
        for k in np.flatnonzero(b.actuator_mask[c]):
            assert np.any(rods.actuator[c] == k)


def curved_line(n=60, R=80.0):
    t = np.linspace(0.0, 1.6, n)
    return np.stack([R * np.sin(t), R * (1 - np.cos(t)), 5.0 * t], axis=1)


def test_the_catheter_starts_at_s_j_and_its_w_turns_with_the_fit_s_roll():
    b = batch()
    model = RodModel(shaft_edges=6, catheter_edges=20, pre_steps=3)
    rods = catheter_rods(b, model)
    cl = curved_line()
    s = arc_length(cl)
    T, V, N = bishop_frames(cl)
    j = np.array([5, 9, 14, 5])
    c = np.array([0, 0, 0, 1])
    phi = np.array([0.3, -1.2, 2.5, 0.0])
    # the fit's proximal frame: u along the tangent, v0 at angle phi in the Bishop frame
    v0 = np.cos(phi)[:, None] * V[j] + np.sin(phi)[:, None] * N[j]
    Rm = np.stack([T[j], v0, np.cross(T[j], v0)], axis=-1)
    q = matrix_to_quat(Rm)
    w = np.zeros((4, 2, 2))
    w[:, 0] = [0.02, 0.0]  # bends towards the fit's v0
    steps = position_steps(rods, model, cl, c, j, q, w, J=4)
    assert steps.rest_length.shape == (2, 3 + 4, 26)
    for k, (ci, jj) in enumerate(zip(c, j)):
        row = np.flatnonzero(steps.problem[ci] == k)
        assert len(row) == 1
        rl = steps.rest_length[ci, row[0]]
        # the catheter's first node sits at the centre line's arc length s_j from the access end
        assert float(node_arc_length(jnp.asarray(rl))[6]) == pytest.approx(s[jj], abs=1e-9)
        np.testing.assert_allclose(rl[6:], b.length[ci] / 20)
        # w in the rod's frame (m1 = the Bishop V transported, m2 = N): towards v0
        np.testing.assert_allclose(
            steps.w[ci, row[0], 0], 0.02 * np.array([np.cos(phi[k]), np.sin(phi[k])]), atol=1e-12
        )
    # the insertion steps grow the first position's rod; the padding repeats the last
    first = steps.rest_length[0, 3]
    np.testing.assert_allclose(steps.rest_length[0, :3], first[None] * (np.arange(1, 4) / 4)[:, None])
    np.testing.assert_allclose(steps.rest_length[0, -1], steps.rest_length[0, -2])
    assert np.all(steps.problem[0, :3] == -1) and steps.problem[1, 4] == -1


def test_advance_pushes_the_rod_along_its_own_path():
    shape, p = uniform_rod(9, 40.0, 100.0, rest_curvature=(0.03, 0.0))
    q, _ = straight(shape, p)
    # a bent shape whose edges keep their rest lengths (an equilibrium's, nearly inextensible):
    # the clamped edge along +x around the base, then turning by 0.03 l per node
    l = np.asarray(p.rest_length)
    theta = np.concatenate([[0.0], np.cumsum(0.03 * l[1:])])
    e = l[:, None] * np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    arc = np.concatenate([[[-l[0] / 2, 0.0, 0.0]], -np.array([[l[0] / 2, 0.0, 0.0]]) + np.cumsum(e, axis=0)])
    q = q.at[:, :3].set(jnp.asarray(arc))
    lam = jnp.linspace(0.0, 1.0, 9)
    new = p.rest_length * 1.25
    qa, la = advance(q, lam, p.rest_length, new, p.base_position, p.base_tangent)
    xs = np.asarray(qa[:, :3])
    # the chord polyline's arc length of the old rod at each new node's rest arc
    s_poly = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(arc, axis=0), axis=1))])
    s_new = np.asarray(node_arc_length(new)) + float(p.rest_length[0]) / 2
    for i in range(2, 9):
        if s_new[i] <= s_poly[-1]:
            k = np.searchsorted(s_poly, s_new[i]) - 1
            f = (s_new[i] - s_poly[k]) / (s_poly[k + 1] - s_poly[k])
            np.testing.assert_allclose(xs[i], (1 - f) * arc[k] + f * arc[k + 1], atol=1e-9)
        else:  # past the old tip, along its tangent
            t = (arc[-1] - arc[-2]) / np.linalg.norm(arc[-1] - arc[-2])
            np.testing.assert_allclose(xs[i], arc[-1] + (s_new[i] - s_poly[-1]) * t, atol=1e-9)
            assert float(la[i]) == 0.0
    # equal rest lengths: nothing moves
    qs, ls = advance(q, lam, p.rest_length, p.rest_length, p.base_position, p.base_tangent)
    np.testing.assert_allclose(np.asarray(qs[2:, :3]), arc[2:], atol=1e-9)
    np.testing.assert_allclose(np.asarray(ls), np.asarray(lam), atol=1e-12)


def test_solve_in_wall_takes_a_start_without_frames():
    from jaxcath.fields.sdf import SdfGrid

    ax = np.arange(-10.0, 60.0, 1.0)
    x, y, z = np.meshgrid(ax, ax[:30] - 5, ax[:30] - 5, indexing="ij")
    wall = wall_from_grid(SdfGrid(np.array([-10.0, -15.0, -15.0]), 1.0, y - 8.0, 100.0), jnp.float64)
    shape, p = uniform_rod(11, 40.0, 500.0)
    q0, _ = straight(shape, p)
    out = jax.eval_shape(lambda q: solve_in_wall(RodShape(11), p, wall, q0=q), q0)
    assert out.force.shape == (11,)
