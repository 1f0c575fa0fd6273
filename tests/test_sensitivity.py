"""``jaxcath sensitivity`` (issue 13): the differentiable design rows, the roll gauge, the anatomy
transforms, off-grid names, the surface penetration, the implicit gradients of a sweep against
the sweep's own values and against central finite differences of whole re-sweeps, and the CLI.

Compiling dominates: one fit program (float64, two configurations) and one gradient program
(``study.sensitivity._jacobians``, about a minute on two cores) are compiled once and shared by
every sweep here, the CLI run included (same configurations, so the same padded shapes). The
float64 mode is the suite's (``tests/conftest.py``).
"""

from __future__ import annotations

import csv
import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import run_cli
from jax.test_util import check_grads

from jaxcath import cli
from jaxcath.anatomy.transform import scale_centre, transform_anatomy
from jaxcath.catheter.design import configuration_from_name, pack_designs
from jaxcath.catheter.kinematics import canonical_roll, chain_points
from jaxcath.catheter.mesh import pack_meshes
from jaxcath.catheter.params import design_parameters, design_rows, parameter_names
from jaxcath.config import ComponentConfig, ComponentsConfig, DesignConfig, load_config
from jaxcath.errors import JaxcathError
from jaxcath.meshes.scene import AortaScene
from jaxcath.polyline import arc_length
from jaxcath.study.sensitivity import sensitivities
from jaxcath.study.sweep import load_aorta, run_sweep

pytestmark = pytest.mark.slow  # float64 sweeps, a gradient program compiled for about a minute

# vmif-20: one actuator (the second slot absent), touches no wall (d_p = 0); mmvif-30-40: two
# actuators, in contact (d_p ~ 109 mm). Converged fits (the finite differences need them), the
# gradient config (segment distance, no point-to-point polish), float64.
NAMES = ("vmif-20", "mmvif-30-40")
BASE = (
    f"design.only={','.join(NAMES)}",
    "output.progress=false",
    "fit.dtype=float64",
    "fit.polish_iterations=0",
    "fit.iterations=20",
    "fit.outer_iterations=3",
    "fit.neighbour_iterations=8",
    "fit.neighbour_rounds=3",
)
SURFACE = "penetration.distance=surface"


def _sweep(*overrides):
    return run_sweep(load_config(None, [*BASE, *overrides]))


@pytest.fixture(scope="module")
def aorta():
    return load_aorta(load_config(None, list(BASE)))


@pytest.fixture(scope="module")
def surface_run():
    """The base sweep of the finite differences, and its sensitivities."""
    result = _sweep(SURFACE)
    return result, sensitivities(result)


@pytest.fixture(scope="module")
def vertex_run(surface_run):  # after surface_run: the fit and gradient programs are compiled there
    result = _sweep()
    return result, sensitivities(result)


def _rows(dp, batch, meshes, c, p):
    """design_rows of configuration c at parameters p (NPAR,), as numpy."""
    out = design_rows(
        jnp.asarray(p, jnp.float64),
        dp.length_of[c],
        dp.diameter_of[c],
        batch.sample_part[c],
        dp.sample_frac[c],
        meshes.ring_part[c],
        dp.ring_frac[c],
        dp.vertex_part[c],
        dp.radial_unit[c],
        batch.actuator_mask[c],
        len(dp.names) - 1,
    )
    return [np.asarray(x) for x in out]


def _packed(batch, meshes, c):
    return [batch.part_length[c], batch.sample_s[c], batch.kappa_max[c], meshes.ring_s[c], meshes.radial[c]]


ROW_NAMES = ("part_length", "sample_s", "kappa_max", "ring_s", "radial")


def _pack(names, comps, design):
    configs = [configuration_from_name(n, comps, design) for n in names]
    K = design.max_actuators
    return pack_designs(configs, design, n_parts=3 * K + 3, n_actuators=K), pack_meshes(
        configs, design.mesh_resolution_mm
    )


# ----------------------------------------------------------------------------- 1. design rows


def test_design_rows_reproduce_the_packed_rows():
    comps, design = ComponentsConfig(), DesignConfig()
    names = ("vmif-20", "mvmif-20-10", "mmvif-30-40")  # padding parts and an absent actuator slot
    batch, meshes = _pack(names, comps, design)
    dp = design_parameters(batch, meshes, comps, design)
    assert dp.names == parameter_names(2)
    assert dp.present[0].tolist() == [True, False] + [True] * 10
    for c in range(len(names)):
        got = _rows(dp, batch, meshes, c, dp.value[c])
        for name, a, b in zip(ROW_NAMES, got, _packed(batch, meshes, c)):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13, err_msg=f"{names[c]} {name}")


@pytest.mark.parametrize("change", ["actuator", "valve", "delta", "all"])
def test_design_rows_at_perturbed_parameters_are_the_perturbed_configuration(change):
    """A numpy twin: the rows at p + dp are those pack_designs/pack_meshes give the changed
    configuration, while its sample and ring counts stay those of the packed one (20 -> 20.3 mm
    keeps ceil(L / 2.15) = 10 samples and ceil(L / 1.1) + 1 = 20 rings; a 6.1 mm valve keeps 18
    vertices around and 3 cap rings)."""
    comps, design = ComponentsConfig(), DesignConfig()
    name = "mvmif-20-10"
    batch, meshes = _pack([name], comps, design)
    dp = design_parameters(batch, meshes, comps, design)
    col = {n: i for i, n in enumerate(dp.names)}
    p = dp.value[0].copy()
    new_name, new_comps, new_design = name, comps, design
    if change in ("actuator", "all"):
        p[col["actuator_1_length_mm"]] = 20.3
        new_name = "mvmif-20.3-10"
    if change in ("valve", "all"):
        p[col["components.valve.diameter_mm"]] = 6.1
        new_comps = ComponentsConfig(valve=ComponentConfig(6.1, comps.valve.length_mm))
    if change in ("delta", "all"):
        p[col["design.delta_mm"]] = 21.0
        new_design = DesignConfig(delta_mm=21.0)
    b2, m2 = _pack([new_name], new_comps, new_design)
    # the topology the gradient holds fixed is unchanged by this perturbation
    for a, b in (
        (batch.sample_part, b2.sample_part),
        (meshes.part, m2.part),
        (meshes.ring, m2.ring),
        (meshes.ring_part, m2.ring_part),
    ):
        np.testing.assert_array_equal(a, b)
    got = _rows(dp, batch, meshes, 0, p)
    for row, a, b in zip(ROW_NAMES, got, _packed(b2, m2, 0)):
        # mesh_template rounds each ring's arc length to 1e-9 mm (its ring keys), so a ring's
        # fraction of its part carries that rounding to the scaled part
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=2e-9 if row == "ring_s" else 1e-12, err_msg=row)
    # and the changed rows really changed
    assert any(not np.allclose(a, b) for a, b in zip(got, _packed(batch, meshes, 0)))


def test_design_parameters_refuse_a_batch_packed_with_other_components():
    comps, design = ComponentsConfig(), DesignConfig()
    batch, meshes = _pack(["mvmif-20-10"], comps, design)
    other = ComponentsConfig(force=ComponentConfig(comps.force.diameter_mm, 21.0))
    with pytest.raises(ValueError, match="does not match"):
        design_parameters(batch, meshes, other, design)


# ----------------------------------------------------------------------------- 2. roll gauge


def _roll_inputs(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w = rng.uniform(-0.08, 0.08, size=(2, 2))
    return jnp.asarray(q), jnp.asarray(w)


# compiled once: op by op, every primitive would compile on its own
_roll = jax.jit(canonical_roll)
_centre_line = jax.jit(chain_points)


def test_canonical_roll_keeps_the_centre_line_and_fixes_the_gauge():
    comps, design = ComponentsConfig(), DesignConfig()
    batch, _ = _pack(["mmvif-30-40", "vmif-20"], comps, design)
    origin = jnp.asarray([1.0, -2.0, 3.0])
    for c in range(2):
        L = jnp.asarray(batch.actuator_length[c])
        rows = (
            jnp.asarray(batch.part_length[c]),
            jnp.asarray(batch.part_actuator[c]),
            jnp.asarray(batch.sample_part[c]),
            jnp.asarray(batch.sample_s[c]),
        )
        for seed in range(5):
            q, w = _roll_inputs(seed)
            w = jnp.where(jnp.asarray(batch.actuator_mask[c])[:, None], w, 0.0)
            q1, w1 = _roll(q, w, L)
            np.testing.assert_allclose(np.linalg.norm(q1), 1.0, atol=1e-12)
            assert float(q1[0]) >= 0
            # the same centre line (the catheter's shape in the world) ...
            np.testing.assert_allclose(
                _centre_line(q1, origin, w1, *rows), _centre_line(q, origin, w, *rows), atol=1e-9
            )
            # ... the same bending magnitudes, with sum_k L_k w_k along +v ...
            np.testing.assert_allclose(np.linalg.norm(w1, axis=1), np.linalg.norm(w, axis=1), atol=1e-12)
            total = np.asarray(jnp.sum(L[:, None] * w1, axis=0))
            assert abs(total[1]) < 1e-12 and total[0] > 0
            np.testing.assert_allclose(total[0], np.linalg.norm(np.asarray(jnp.sum(L[:, None] * w, axis=0))))
            # ... and idempotent
            q2, w2 = _roll(q1, w1, L)
            np.testing.assert_allclose(q2, q1, atol=1e-12)
            np.testing.assert_allclose(w2, w1, atol=1e-12)


def test_canonical_roll_straight_catheter_unchanged():
    q, _ = _roll_inputs(3)
    q = jnp.where(q[0] < 0, -q, q)
    q1, w1 = _roll(q, jnp.zeros((2, 2)), jnp.asarray([30.0, 40.0]))
    np.testing.assert_allclose(q1, q, atol=1e-12)
    np.testing.assert_array_equal(w1, 0.0)


def test_canonical_roll_gradients():
    a = jnp.asarray([0.3, -1.2, 0.7, 2.0])
    b = jnp.asarray([[1.0, -0.5], [0.25, 2.0]])

    @jax.jit
    def f(q, w, L):
        q1, w1 = canonical_roll(q, w, L)
        return jnp.sum(a * q1) + 30.0 * jnp.sum(b * w1)

    grad = jax.jit(jax.grad(f, argnums=(0, 1, 2)))
    L = jnp.asarray([30.0, 40.0])
    for seed in range(4):
        q, w = _roll_inputs(10 + seed)
        g = grad(q, w, L)
        assert all(np.all(np.isfinite(x)) for x in g)
        assert np.any(np.asarray(g[1]) != 0)
        # and they are the derivative (central differences in float64, both modes)
        check_grads(f, (q, w, L), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5, rtol=1e-5)
    # a padding slot (length 0) has no say in the gauge
    q, w = _roll_inputs(20)
    L = jnp.asarray([30.0, 0.0])
    assert all(np.all(np.isfinite(x)) for x in grad(q, w, L))
    q1, _ = _roll(q, w, L)
    q2, _ = _roll(q, w.at[1].set(jnp.asarray([-0.05, 0.07])), L)
    np.testing.assert_array_equal(q1, q2)


# ----------------------------------------------------------------------------- 3. anatomy transforms


def _interior(cl):
    n = len(cl)
    return cl[n // 6 : n - n // 6]  # away from the capped ends


def test_radius_scale_scales_the_inscribed_radius(aorta):
    r = 1.1
    scaled = transform_anatomy(aorta, radius_scale=r)
    np.testing.assert_array_equal(scaled.centerline, aorta.centerline)  # the centre line stays
    pts = _interior(aorta.centerline)
    r0 = AortaScene(aorta.vertices, aorta.faces).inscribed_radius(pts)
    r1 = AortaScene(scaled.vertices, scaled.faces).inscribed_radius(pts)
    assert np.all(r0 > 3)
    np.testing.assert_allclose(r1 / r0, r, rtol=0.01)
    if aorta.radius is not None:
        np.testing.assert_allclose(scaled.radius, r * aorta.radius)
    assert any("aorta.radius_scale" in n for n in scaled.notes)


def test_scale_scales_distances(aorta):
    s = 1.15
    scaled = transform_anatomy(aorta, scale=s)
    cl0, cl1 = aorta.centerline, scaled.centerline
    d0 = np.linalg.norm(cl0[:, None] - cl0[None, ::7], axis=-1)
    d1 = np.linalg.norm(cl1[:, None] - cl1[None, ::7], axis=-1)
    np.testing.assert_allclose(d1, s * d0, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(arc_length(cl1), s * arc_length(cl0), rtol=1e-12, atol=1e-9)
    # about the centre line's bounding-box centre, which stays
    np.testing.assert_allclose(scale_centre(cl1), scale_centre(cl0), atol=1e-9)
    # the lumen scales too
    pts0, pts1 = _interior(cl0), _interior(cl1)
    r0 = AortaScene(aorta.vertices, aorta.faces).inscribed_radius(pts0)
    r1 = AortaScene(scaled.vertices, scaled.faces).inscribed_radius(pts1)
    np.testing.assert_allclose(r1 / r0, s, rtol=1e-4)


def test_transforms_identity_and_order(aorta):
    same = transform_anatomy(aorta, 1.0, 1.0)
    np.testing.assert_array_equal(same.vertices, aorta.vertices)
    np.testing.assert_array_equal(same.centerline, aorta.centerline)
    np.testing.assert_array_equal(same.faces, aorta.faces)
    # the two maps commute (the scale maps feet on the centre line to feet on the scaled one)
    a = transform_anatomy(transform_anatomy(aorta, radius_scale=0.9), scale=1.2)
    b = transform_anatomy(transform_anatomy(aorta, scale=1.2), radius_scale=0.9)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-9)
    np.testing.assert_allclose(a.centerline, b.centerline, atol=1e-9)
    # and the config applies them when loading
    loaded = load_aorta(load_config(None, [*BASE, "aorta.scale=1.2", "aorta.radius_scale=0.9"]))
    both = transform_anatomy(aorta, scale=1.2, radius_scale=0.9)
    np.testing.assert_allclose(loaded.vertices, both.vertices, atol=1e-9)
    np.testing.assert_allclose(loaded.centerline, both.centerline, atol=1e-9)


@pytest.mark.parametrize(
    "override,key",
    [
        ("aorta.scale=0", "aorta.scale"),
        ("aorta.scale=-1", "aorta.scale"),
        ("aorta.radius_scale=5", "aorta.radius_scale"),
        ("aorta.scale=nan", "aorta.scale"),
    ],
)
def test_anatomy_scale_out_of_range(override, key):
    with pytest.raises(JaxcathError) as exc:
        load_config(None, [override])
    msg = str(exc.value)
    assert key in msg and "\n" not in msg


# ----------------------------------------------------------------------------- 4. primal of sensitivities


@pytest.mark.parametrize("which", ["surface", "vertex"])
def test_sensitivities_primal_is_the_sweeps(which, surface_run, vertex_run):
    result, sens = surface_run if which == "surface" else vertex_run
    assert result.cfg.penetration.distance == which
    assert list(sens.names) == list(NAMES)
    np.testing.assert_allclose(sens.d_p, result.scores.d_p, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sens.theta, result.scores.theta, rtol=1e-9, atol=1e-12)
    ranked = result.scores.ranked
    assert ranked.all()
    np.testing.assert_allclose(sens.score, result.scores.score, rtol=1e-9)
    assert sens.d_p[0] == 0 and sens.d_p[1] > 10  # vmif-20 out of contact, mmvif-30-40 in it
    assert sens.parameters == parameter_names(2) + ("aorta.scale", "aorta.radius_scale")
    assert sens.units[-2:] == ("1", "1") and set(sens.units[:-2]) == {"mm"}
    pres = sens.present
    assert pres.sum(axis=1).tolist() == [13, 14]
    for g in (sens.grad_d_p, sens.grad_theta, sens.grad_score, sens.elasticity_score):
        assert np.all(np.isfinite(g[pres])), which
    # an absent actuator slot, and the d_p of a configuration out of contact, have no gradient
    assert np.all(sens.grad_d_p[0] == 0) and np.all(sens.grad_theta[0, ~pres[0]] == 0)
    # theta = max_k L_k |w_k| depends on no diameter and not on the lumen radius
    diam = [k for k, n in enumerate(sens.parameters) if "diameter" in n] + [len(sens.parameters) - 1]
    np.testing.assert_array_equal(sens.grad_theta[:, diam], 0.0)
    # mmvif-30-40 presses on the wall: a wider lumen lowers d_p, a thicker valve raises it
    col = {n: k for k, n in enumerate(sens.parameters)}
    assert sens.grad_d_p[1, col["aorta.radius_scale"]] < 0
    assert sens.grad_d_p[1, col["components.valve.diameter_mm"]] > 0
    # the score's gradient and elasticity are those of eq. (11) with the sweep's normalisers
    a, b = result.cfg.score.alpha, result.cfg.score.beta
    np.testing.assert_allclose(sens.grad_score, a * sens.grad_d_p / sens.d_ref + b * sens.grad_theta / sens.theta_ref)
    np.testing.assert_allclose(sens.elasticity_score, sens.value * sens.grad_score / sens.score[:, None])


def test_surface_and_vertex_share_the_fit(surface_run, vertex_run):
    (rs, ss), (rv, sv) = surface_run, vertex_run
    np.testing.assert_array_equal(rs.q, rv.q)  # the penetration measure does not enter the fit
    np.testing.assert_array_equal(ss.theta, sv.theta)
    np.testing.assert_array_equal(ss.grad_theta, sv.grad_theta)
    # the surface is nearer than the nearest vertex: less penetration
    assert 0 < rs.scores.d_p[1] <= rv.scores.d_p[1]


# ----------------------------------------------------------------------------- 5. finite differences


def _structure(result):
    """What the gradient holds fixed: positions, sample and mesh counts, each window's points."""
    s = arc_length(result.aorta.centerline)
    window = np.searchsorted(s, s[result.j] + result.batch.length[result.c] + 1e-3, side="right") - result.j
    return {
        "c": result.c,
        "j": result.j,
        "samples": result.batch.sample_mask.sum(1),
        "vertices": result.mesh_batch().mask.sum(1),
        "rings": result.mesh_batch().ring_s.shape,
        "sample_part": result.batch.sample_part,
        "window": window,
    }


# Central differences of whole re-sweeps (new positions, windows, starts, fits and eq. 10) at
# p +- h. The model is only piecewise smooth: a part's sample count (ceil(L / 2.15)), the mesh's
# ring counts and each window's aorta points (those within the catheter's length) are steps
# the derivative does not see, so differences are compared only where they stay fixed (checked,
# _structure). Which start wins each problem is a step too: a length of an actuator moves the
# fit enough to flip winners between nearly equal local minima, each flip a jump of up to
# ~1 mm^2 in one d_pj (mmvif-30-40 has jumps between L1 = 29.9999 and 30.0 mm), so actuator
# lengths are not compared here. The valve diameter and the lumen radius do not enter the fit at
# all (tight tolerance); the force length and the scale move it a little (5%: measured 18.60
# against 18.39, -1314.7 against -1336.1). theta is the fit's own bending: 4 digits.
FD_CASES = [
    # parameter, step, relative tolerance of d_p's gradient
    ("components.valve.diameter_mm", 0.01, 0.02),
    ("aorta.radius_scale", 1e-4, 0.02),
    ("components.force.length_mm", 0.01, 0.05),
    ("aorta.scale", 1e-4, 0.05),
]


@pytest.mark.parametrize("par,h,rtol", FD_CASES, ids=[c[0] for c in FD_CASES])
def test_gradients_match_finite_differences(surface_run, par, h, rtol):
    result, sens = surface_run
    k = sens.parameters.index(par)
    value = float(sens.value[1, k])
    assert np.all(sens.value[:, k] == value)  # a shared parameter
    plus, minus = (_sweep(SURFACE, f"{par}={value + sign * h!r}") for sign in (1, -1))
    base = _structure(result)
    for other in (plus, minus):
        for key, v in _structure(other).items():
            np.testing.assert_array_equal(v, base[key], err_msg=f"{par}: the {key} changed; no derivative there")
        assert other.scores.ranked.all()
    fd_d = (plus.scores.d_p - minus.scores.d_p) / (2 * h)
    fd_t = (plus.scores.theta - minus.scores.theta) / (2 * h)
    # mmvif-30-40, in contact
    g = sens.grad_d_p[1, k]
    assert abs(fd_d[1]) > 0.1, fd_d
    assert g == pytest.approx(fd_d[1], rel=rtol), (g, fd_d[1])
    # vmif-20 touches no wall at p - h, p, p + h: d_p and its gradient are 0
    assert plus.scores.d_p[0] == minus.scores.d_p[0] == 0 and sens.grad_d_p[0, k] == 0
    for c in range(2):
        gt = sens.grad_theta[c, k]
        if "diameter" in par or par == "aorta.radius_scale":
            # not in the fit: the fit, and so theta, are the same to the bit
            assert gt == 0 and fd_t[c] == 0
        else:
            assert abs(fd_t[c]) > 1e-4, fd_t
            assert gt == pytest.approx(fd_t[c], rel=1e-3, abs=1e-7), (NAMES[c], gt, fd_t[c])


# ----------------------------------------------------------------------------- 6. off-grid names


def test_off_grid_configuration_names():
    comps, design = ComponentsConfig(), DesignConfig()
    c = configuration_from_name("mvmif-23.4-11.2", comps, design)
    assert c.actuator_lengths_mm == (23.4, 11.2)
    assert c.name == "mvmif-23.4-11.2" and c.family == 2
    assert [p.kind for p in c.parts] == [
        "spacer",
        "actuator",
        "spacer",
        "valve",
        "spacer",
        "actuator",
        "spacer",
        "ivus",
        "force",
    ]
    # on-grid lengths written with decimals are the grid's configuration
    assert configuration_from_name("mvmif-20.0-10.00", comps, design).name == "mvmif-20-10"
    # and through the config
    cfg = load_config(None, ["design.only=mvmif-23.4-11.2,vmif-20"])
    batch, _ = _pack(["mvmif-23.4-11.2", "vmif-20"], cfg.components, cfg.design)
    np.testing.assert_allclose(batch.actuator_length[0], [23.4, 11.2])


@pytest.mark.parametrize(
    "name,fragment", [("mvmif-95-10", "95"), ("mvmif-23.4-9.9", "9.9"), ("vmif-5", "5"), ("mmvif-30-90.5", "90.5")]
)
def test_off_grid_names_out_of_range(name, fragment):
    with pytest.raises(JaxcathError) as exc:
        configuration_from_name(name, ComponentsConfig(), DesignConfig())
    msg = str(exc.value)
    assert msg.startswith("design.only") and name in msg and fragment in msg and "\n" not in msg


# ----------------------------------------------------------------------------- 7. surface penetration


def test_surface_penetration_is_at_most_the_vertex_one():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    scene = AortaScene(np.asarray(sphere.vertices), np.asarray(sphere.faces))
    rng = np.random.default_rng(0)
    u = rng.normal(size=(6, 200, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    radius = rng.uniform(2.0, 14.0, size=(6, 200, 1))
    radius[0] = rng.uniform(0.0, 9.0, size=(200, 1))  # all well inside (the inradius is ~9.9)
    pts = u * radius
    mask = np.ones(pts.shape[:2], bool)
    mask[1, 150:] = False  # padding is not counted
    dv, nv, _ = scene.penetration(pts, mask, distance="vertex")
    ds, ns, _ = scene.penetration(pts, mask, distance="surface")
    np.testing.assert_array_equal(nv, ns)  # the same vertices are outside
    assert dv[0] == ds[0] == 0 and nv[0] == 0
    assert np.all(ds[1:] > 0)
    assert np.all(ds <= dv * (1 + 1e-6))
    assert np.all(ds[1:] < 0.95 * dv[1:])  # strictly nearer than the vertices
    # per point: the nearest triangle is at about r - 10 (the faces lie just inside the sphere)
    out, wall = scene.contacts(pts, mask, distance="surface")
    dist = np.linalg.norm(pts - wall, axis=-1)[out]
    r = radius[..., 0][out]
    assert np.all(dist <= r - 10 + 0.2) and np.all(dist >= r - 10 - 1e-4)
    expect = [np.sum(((radius[b, :, 0] - 10) ** 2)[out[b]]) for b in range(6)]
    np.testing.assert_allclose(ds, expect, rtol=0.15, atol=1e-9)


# ----------------------------------------------------------------------------- 8. the CLI


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory, vertex_run):  # after the sweeps: the gradient program is compiled
    root = tmp_path_factory.mktemp("sens") / "outputs"
    # the fixture's configurations (same padded shapes, so the gradient program is reused: a new
    # set would compile it again, about a minute); the default fit settings and float32 fit
    argv = ["sensitivity", f"design.only={','.join(NAMES)}", f"output.root={root}", "output.progress=false"]
    rc, out, err = run_cli(argv)
    return rc, root, out, err


def test_cli_sensitivity_folder(cli_run):
    rc, root, out, err = cli_run
    assert rc == 0, err
    assert "Traceback" not in err and "jaxcath: error" not in err
    (folder,) = list(root.iterdir())
    assert folder.name.startswith("sensitivity-")
    assert f"run folder: {folder}" in out
    assert {p.name for p in folder.iterdir()} == {
        "sensitivity.csv",
        "sensitivity.png",
        "scores.csv",
        "config.toml",
        "manifest.json",
    }
    text = (folder / "sensitivity.csv").read_text()
    assert (
        text.splitlines()[0] == "name,parameter,value,unit,d_p,theta_rad,grad_d_p,grad_theta,grad_score,"
        "elasticity_score,theta_tie,grad_theta_first"
    )
    with open(folder / "sensitivity.csv") as fh:
        rows = list(csv.DictReader(fh))
    by_name = {n: [r for r in rows if r["name"] == n] for n in NAMES}
    assert len(rows) == 13 + 14
    # vmif-20: 1 actuator + 8 rigid + actuator diameter + delta + 2 anatomy (no absent slot)
    vm = [r["parameter"] for r in by_name["vmif-20"]]
    assert len(vm) == 13 and "actuator_2_length_mm" not in vm and vm[0] == "actuator_1_length_mm"
    assert vm[-2:] == ["aorta.scale", "aorta.radius_scale"]
    assert len(by_name["mmvif-30-40"]) == 14
    for r in rows:
        assert r["unit"] == ("1" if r["parameter"].startswith("aorta.") else "mm")
        for key in ("value", "d_p", "theta_rad", "grad_d_p", "grad_theta", "grad_score", "grad_theta_first"):
            assert np.isfinite(float(r[key])), r
        assert r["theta_tie"] in ("0", "1")
        if r["theta_tie"] == "0":
            assert r["grad_theta_first"] == r["grad_theta"]
    # the primal is the sweep's: d_p and theta as in scores.csv
    with open(folder / "scores.csv") as fh:
        scores = {r["name"]: r for r in csv.DictReader(fh)}
    for n in NAMES:
        for r in by_name[n]:
            assert float(r["d_p"]) == pytest.approx(float(scores[n]["d_p"]), rel=1e-5, abs=1e-6)
            assert float(r["theta_rad"]) == pytest.approx(float(scores[n]["theta_rad"]), rel=1e-5)
    # the gradient config was applied and recorded
    cfg = load_config(folder / "config.toml")
    assert cfg.fit.distance == "segment" and cfg.fit.polish_iterations == 0
    man = json.loads((folder / "manifest.json").read_text())
    assert man["kind"] == "sensitivity" and man["configurations"] == 2
    assert man["parameters"][-2:] == ["aorta.scale", "aorta.radius_scale"]
    assert man["provenance"]["command"].startswith("jaxcath sensitivity") and man["provenance"]["inputs"] == {}
    assert set(man["files"]) == {"sensitivity.csv", "sensitivity.png", "scores.csv", "config.toml"}
    assert man["theta_tie_rtol"] == pytest.approx(cfg.fit.ftol) and "midpoint" in man["theta_tie_gradient"]
    assert man["theta_ties"] == sum(by_name[n][0]["theta_tie"] == "1" for n in NAMES)
    for name, digest in man["files"].items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, name
    assert (folder / "sensitivity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_sensitivity_key_typo(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    rc = cli.main(["sensitivity", "design.only=vmif-20", "optimise.steps=3", f"output.root={root}"])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == ""
    assert cap.err.startswith("jaxcath: error: ") and cap.err.count("\n") == 1
    assert "optimise.steps" in cap.err and "optimize.steps" in cap.err
    assert not root.exists() or not any(root.iterdir())


def test_cli_help_lists_sensitivity():
    assert "sensitivity" in cli.build_parser().format_help()


# ----------------------------------------------------------------------------- theta's maximiser


def test_theta_maximisers_are_the_first_maximum_of_each_configuration():
    """The vectorised maximiser (issue 23) against the per-configuration loop it replaced:
    np.argmax over (positions in problem order, actuators), ties and NaN included."""
    from jaxcath.study.sensitivity import theta_maximisers

    rng = np.random.default_rng(5)
    C, N, K = 9, 120, 2
    c = rng.integers(0, C - 1, N)  # the last configuration has no positions
    bend = np.round(rng.uniform(0, 3, (N, K)), 1)  # rounded: exact ties within configurations
    bend[7, 1] = np.nan
    theta, at, k = theta_maximisers(bend, c, C)
    order = np.argsort(c, kind="stable")
    bounds = np.searchsorted(c[order], np.arange(C + 1))
    for ci in range(C):
        rows = order[bounds[ci] : bounds[ci + 1]]
        if len(rows) == 0:
            assert np.isnan(theta[ci]) and at[ci] == -1 and k[ci] == -1
            continue
        vals = bend[rows]
        r, kk = np.unravel_index(np.argmax(vals), vals.shape)
        np.testing.assert_equal(theta[ci], vals[r, kk])
        assert (at[ci], k[ci]) == (rows[r], kk)


def test_theta_ties_relative_to_the_fit_tolerance():
    """Terms within tie_rtol (fit.ftol) of theta with another derivative are a tie: grad_theta is
    the per-parameter midpoint of the tied terms' derivatives, the first maximiser's elsewhere;
    terms further away, and tied terms with the same derivative, are no tie."""
    from jaxcath.config import FitConfig
    from jaxcath.study.sensitivity import theta_gradient, theta_maximisers, tie_rtol

    assert tie_rtol(FitConfig()) == FitConfig().ftol
    assert tie_rtol(FitConfig(ftol=1e-12)) == 64 * np.finfo(np.float32).eps
    assert tie_rtol(FitConfig(ftol=1e-16, dtype="float64")) == 64 * np.finfo(np.float64).eps
    rtol = 1e-4
    # configuration 0: a tie 3e-6 apart (relative), as mmvif-30-10's 4.9e-6 in issue 24; 1: the
    # second term 1e-3 below, no tie; 2: two terms on the same bound (equal derivatives), no tie;
    # 3: three tied terms, the midpoint per parameter
    c = np.array([0, 0, 1, 1, 2, 2, 3, 3, 3])
    bend = np.array([[1.645, 0], [1.645 * (1 - 3e-6), 0], [2.0, 0], [2.0 * (1 - 1e-3), 0], [1.2, 0], [1.2, 0]])
    bend = np.concatenate([bend, [[1.0, 0.0], [0.0, 1.0 - 1e-5], [1.0 - 2e-5, 0.0]]])
    jbend = np.zeros((9, 2, 2))
    jbend[0, 0], jbend[1, 0] = [0.2, -1.0], [0.6, 1.0]
    jbend[2, 0], jbend[3, 0] = [0.3, 0.1], [0.9, 0.0]
    jbend[4, 0], jbend[5, 0] = [0.05, 0.0], [0.05, 0.0]
    jbend[6, 0], jbend[7, 1], jbend[8, 0] = [1.0, 0.0], [0.0, 2.0], [3.0, -1.0]
    theta, at, k = theta_maximisers(bend, c, 4)
    grad, first, tie = theta_gradient(bend, jbend, c, theta, at, k, rtol)
    np.testing.assert_array_equal(tie, [True, False, False, True])
    np.testing.assert_allclose(first, [[0.2, -1.0], [0.3, 0.1], [0.05, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(grad, [[0.4, 0.0], [0.3, 0.1], [0.05, 0.0], [1.5, 0.5]])
    # the old absolute-looking 1e-6 missed configuration 0's tie
    _, _, tie6 = theta_gradient(bend, jbend, c, theta, at, k, 1e-6)
    assert not tie6[0]
