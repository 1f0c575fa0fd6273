"""Wall contact of the rod (jaxcath.mechanics.contact) against closed forms.

Walls are given by their exact signed distance on a grid (a plane, a torus), so the tests
measure the contact law and the solver, not a mesh's tessellation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.fields.sdf import SdfGrid
from jaxcath.mechanics.contact import (
    ContactData,
    ContactOptions,
    contact_energy,
    insert,
    solve_in_wall,
    wall_distance,
    wall_from_grid,
)
from jaxcath.mechanics.newton import RodStatus
from jaxcath.mechanics.rod import RodShape, uniform_rod


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def grid_of(fn, lo, hi, spacing) -> SdfGrid:
    lo = np.asarray(lo, float)
    n = np.ceil((np.asarray(hi, float) - lo) / spacing).astype(int) + 1
    axes = [lo[k] + spacing * np.arange(n[k]) for k in range(3)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    return SdfGrid(origin=lo, spacing=spacing, values=fn(x, y, z), band_mm=100.0)


def rod_params(nodes, length, EI, **kw):
    _, p = uniform_rod(nodes, length, EI, dtype=jnp.float64, **kw)
    return p


# a cantilever along +x, bending towards +y under a tip load, onto the plane y = d
L, EI, R_ROD = 100.0, 1000.0, 0.5


def plane_wall(d):
    grid = grid_of(lambda x, y, z: y - d, (-8.0, -8.0, -8.0), (L + 8.0, d + 8.0, 8.0), 1.0)
    return wall_from_grid(grid, jnp.float64)


def test_contact_energy_gradient_is_the_multiplier_force():
    wall = plane_wall(3.0)
    data = ContactData(jnp.asarray(0.7), jnp.asarray(50.0), jnp.asarray(R_ROD), jnp.asarray(True))
    for y in (1.0, 2.49, 2.6, 3.5):
        x = jnp.array([40.0, y, 0.3])
        g = np.asarray(jax.grad(contact_energy)(x, (data, wall)))
        c = float(wall_distance(wall, x)) + R_ROD
        expect = max(0.0, 0.7 + 50.0 * c)
        np.testing.assert_allclose(g, [0.0, expect, 0.0], atol=1e-8)
    off = data._replace(active=jnp.asarray(False))
    assert float(contact_energy(jnp.array([40.0, 5.0, 0.0]), (off, wall))) == 0.0


@pytest.mark.parametrize("penalty", [0.3, 3.0])
def test_cantilever_resting_on_a_plane_carries_the_beam_theory_reaction(penalty):
    """A tip load P bends the cantilever onto a plane at the tip: the plane carries
    R = P - 3 EI delta / L^3 (delta the tip's free travel to the wall), whatever rho is."""
    P, delta = 0.2, 2.0  # free deflection P L^3 / 3EI = 6.7 mm > delta: it touches
    nodes = 41
    params = rod_params(nodes, L, EI, radius_mm=R_ROD, tip_force=(0.0, P, 0.0))
    wall = plane_wall(delta + R_ROD)
    sol = jax.jit(lambda p, w: solve_in_wall(RodShape(nodes), p, w, contact=ContactOptions(penalty=penalty)))(
        params, wall
    )
    assert int(sol.status) == int(RodStatus.CONVERGED)
    force = np.asarray(sol.force)
    expect = P - 3 * EI * delta / L**3
    # small deflection (delta / L = 2%): beam theory holds to O((delta/L)^2) of the load
    assert force.sum() == pytest.approx(expect, rel=0.01)
    assert force[-1] == pytest.approx(force.sum(), rel=1e-6)  # the tip alone touches
    assert np.min(np.asarray(sol.gap)) >= -1e-3
    assert float(sol.rod.x[-1, 1]) == pytest.approx(delta, abs=1e-3)


def test_wall_force_does_not_depend_on_the_penalty():
    """The contact law's numerical parameter changed 10x moves the wall force by far less
    than 5% (issue 25's criterion): the augmented Lagrangian's fixed point is rho-free."""
    P, delta, nodes = 0.2, 2.0, 41
    params = rod_params(nodes, L, EI, radius_mm=R_ROD, tip_force=(0.0, P, 0.0))
    wall = plane_wall(delta + R_ROD)
    run = jax.jit(lambda p, w, o: solve_in_wall(RodShape(nodes), p, w, contact=o), static_argnums=2)
    f1 = float(np.sum(run(params, wall, ContactOptions(penalty=0.5)).force))
    f2 = float(np.sum(run(params, wall, ContactOptions(penalty=5.0)).force))
    assert abs(f2 - f1) <= 1e-3 * f1


def test_no_contact_no_force():
    """A load that stops short of the wall leaves every multiplier 0 and the free elastica."""
    nodes = 21
    params = rod_params(nodes, L, EI, radius_mm=R_ROD, tip_force=(0.0, 0.01, 0.0))  # 0.33 mm tip
    sol = solve_in_wall(RodShape(nodes), params, plane_wall(5.0))
    assert int(sol.status) == int(RodStatus.CONVERGED)
    assert float(jnp.max(sol.force)) == 0.0
    assert float(sol.rod.x[-1, 1]) == pytest.approx(0.01 * L**3 / (3 * EI), rel=2e-3)


# a torus of centre-line radius R and lumen radius a around the z axis; the rod starts on the
# centre circle at (R, 0, 0) along +y, its normal towards the axis
R_T, A_T = 30.0, 4.0


def torus_wall():
    fn = lambda x, y, z: np.sqrt((np.sqrt(x * x + y * y) - R_T) ** 2 + z * z) - A_T
    grid = grid_of(fn, (-8.0, -10.0, -8.0), (R_T + 10.0, R_T + 10.0, 8.0), 0.5)
    return wall_from_grid(grid, jnp.float64)


def torus_rod(nodes, curvature):
    return rod_params(
        nodes,
        R_T * np.pi / 2,
        EI,
        radius_mm=0.5,
        rest_curvature=(curvature, 0.0),
        base_position=(R_T, 0.0, 0.0),
        base_tangent=(0.0, 1.0, 0.0),
        base_normal=(-1.0, 0.0, 0.0),
    )


@pytest.mark.slow
def test_precurved_rod_in_a_torus_rests_on_the_centre_circle_without_force():
    nodes = 41
    wall = torus_wall()
    sols = jax.jit(lambda p, w: insert(RodShape(nodes), p, w, jnp.linspace(0.25, 1.0, 4)))(
        torus_rod(nodes, 1.0 / R_T), wall
    )
    last = jax.tree_util.tree_map(lambda a: a[-1], sols)
    assert int(last.status) == int(RodStatus.CONVERGED)
    x = np.asarray(last.rod.x)[1:]
    rho = np.hypot(x[:, 0], x[:, 1])
    np.testing.assert_allclose(rho, R_T, atol=0.01)
    np.testing.assert_allclose(x[:, 2], 0.0, atol=1e-6)
    assert float(jnp.max(last.force)) == 0.0


@pytest.mark.slow
def test_straight_rod_in_a_torus_stays_inside_and_presses_on_the_outer_wall():
    nodes = 41
    wall = torus_wall()
    run = jax.jit(
        lambda p, w, o: insert(RodShape(nodes), p, w, jnp.linspace(0.1, 1.0, 10), contact=o), static_argnums=2
    )
    sols = run(torus_rod(nodes, 0.0), wall, ContactOptions())
    assert np.all(np.asarray(sols.status) == int(RodStatus.CONVERGED))
    last = jax.tree_util.tree_map(lambda a: a[-1], sols)
    assert np.min(np.asarray(last.gap)) >= -1e-3  # inside the lumen everywhere
    force = np.asarray(last.force)
    assert force.sum() > 0
    x = np.asarray(last.rod.x)
    touching = force > 1e-6 * force.max()
    rho = np.hypot(x[:, 0], x[:, 1])
    # the distal contacts are on the outer wall (the rod, straight at rest, bows outwards)
    assert np.all(rho[touching][-1:] > R_T + A_T - 0.5 - 0.01)
    # the same equilibrium with a 10x penalty: forces within 5%
    other = run(torus_rod(nodes, 0.0), wall, ContactOptions(penalty=10.0))
    f2 = np.asarray(jax.tree_util.tree_map(lambda a: a[-1], other).force)
    assert abs(f2.sum() - force.sum()) <= 0.05 * force.sum()
    assert abs(f2.max() - force.max()) <= 0.05 * force.max()
