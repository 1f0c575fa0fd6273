"""The wall's cubic B-spline field (jaxcath.fields.spline) against closed forms and SciPy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from jaxcath.fields.sdf import SdfGrid, build_sdf
from jaxcath.fields.spline import PAD, sample_spline, spline_field, spline_weights


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def sphere_grid(radius=6.0, spacing=0.5, half=10.0) -> SdfGrid:
    """The exact signed distance to a sphere at the origin on a grid (no mesh)."""
    n = int(round(2 * half / spacing)) + 1
    ax = -half + spacing * np.arange(n)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    values = np.sqrt(x * x + y * y + z * z) - radius
    return SdfGrid(origin=np.full(3, -half), spacing=spacing, values=values, band_mm=half)


def sampler(field):
    args = [jnp.asarray(a) for a in (field.coefficients, field.origin, field.spacing, field.lo, field.hi)]
    return lambda p: sample_spline(*args, p)


def test_weights_are_a_partition_of_unity_and_cubic_b_spline():
    t = np.linspace(0.0, 1.0, 11)
    w = np.asarray(spline_weights(jnp.asarray(t)))
    np.testing.assert_allclose(w.sum(axis=-1), 1.0, atol=1e-14)

    # the B-spline basis centred at 0, evaluated at the knots' offsets
    def basis(x):
        x = np.abs(x)
        return np.where(x < 1, (4 - 6 * x**2 + 3 * x**3) / 6, np.where(x < 2, (2 - x) ** 3 / 6, 0.0))

    ref = np.stack([basis(t + 1), basis(t), basis(t - 1), basis(t - 2)], axis=-1)
    np.testing.assert_allclose(w, ref, atol=1e-14)


def test_spline_interpolates_the_grid_at_voxel_centres():
    grid = sphere_grid()
    f = sampler(spline_field(grid, np.float64))
    rng = np.random.default_rng(0)
    idx = rng.integers(0, grid.values.shape[0], size=(200, 3))
    pts = grid.origin + grid.spacing * idx
    got = np.asarray(jax.vmap(f)(jnp.asarray(pts)))
    np.testing.assert_allclose(got, grid.values[idx[:, 0], idx[:, 1], idx[:, 2]], atol=1e-9)


def test_spline_equals_scipy_map_coordinates_inside():
    """The same spline SciPy evaluates (order 3), away from the grid's edge where the two
    treat the boundary differently."""
    rng = np.random.default_rng(1)
    values = rng.normal(size=(14, 15, 16))
    grid = SdfGrid(origin=np.array([1.0, -2.0, 0.5]), spacing=0.7, values=values, band_mm=1.0)
    f = sampler(spline_field(grid, np.float64))
    g = rng.uniform(5.0, 8.0, size=(100, 3))  # grid coordinates, >= 5 voxels from every edge
    pts = grid.origin + grid.spacing * g
    got = np.asarray(jax.vmap(f)(jnp.asarray(pts)))
    padded = np.pad(values, PAD, mode="reflect", reflect_type="odd")
    ref = ndimage.map_coordinates(padded, (g + PAD).T, order=3, mode="mirror")
    np.testing.assert_allclose(got, ref, atol=1e-10)


def test_sphere_distance_and_normal():
    """Near a sphere of radius 12 voxels, the spline reads the distance to 1e-3 of a voxel and
    its gradient is the radial unit normal to 1e-3."""
    grid = sphere_grid()
    f = sampler(spline_field(grid, np.float64))
    rng = np.random.default_rng(2)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(4.0, 8.0, size=(300, 1))
    pts = jnp.asarray(d * r)
    val = np.asarray(jax.vmap(f)(pts))
    np.testing.assert_allclose(val, r[:, 0] - 6.0, atol=1e-3 * grid.spacing)
    grad = np.asarray(jax.vmap(jax.grad(f))(pts))
    np.testing.assert_allclose(grad, d, atol=1e-3)


def test_gradient_is_continuous_across_voxel_faces_and_matches_finite_differences():
    grid = sphere_grid()
    f = sampler(spline_field(grid, np.float64))
    face = grid.origin[0] + grid.spacing * 27  # a voxel face along x (a knot plane)
    eps = 1e-7
    for y, z in [(0.3, 0.1), (1.2, -0.7), (-0.4, 2.2)]:
        a = np.asarray(jax.grad(f)(jnp.array([face - eps, y, z])))
        b = np.asarray(jax.grad(f)(jnp.array([face + eps, y, z])))
        np.testing.assert_allclose(a, b, atol=1e-5)  # C1 (the trilinear field jumps here)
        ha = np.asarray(jax.hessian(f)(jnp.array([face - eps, y, z])))
        hb = np.asarray(jax.hessian(f)(jnp.array([face + eps, y, z])))
        np.testing.assert_allclose(ha, hb, atol=1e-4)  # C2
    p = jnp.array([5.13, 1.71, -2.29])
    g = np.asarray(jax.grad(f)(p))
    h = 1e-6
    fd = np.array([(f(p.at[k].add(h)) - f(p.at[k].add(-h))) / (2 * h) for k in range(3)])
    np.testing.assert_allclose(g, fd, rtol=1e-7, atol=1e-9)


def test_past_the_grid_the_field_grows_and_points_back():
    grid = sphere_grid(half=8.0)
    f = sampler(spline_field(grid, np.float64))
    edge = np.array([8.0, 0.5, 0.5])
    # a linear field is reproduced (the odd-reflection padding), up to the prefilter's boundary
    # effect of 0.27^PAD at the grid's own edge
    values = np.fromfunction(lambda i, j, k: 2 * i - j + 0.5 * k, (16, 17, 18))
    fl = sampler(spline_field(SdfGrid(origin=np.zeros(3), spacing=1.0, values=values, band_mm=1.0), np.float64))
    for p, tol in (([0.0, 0.0, 0.0], 1e-3), ([15.0, 16.0, 17.0], 1e-3), ([7.3, 8.2, 8.9], 1e-6)):
        assert float(fl(jnp.asarray(p))) == pytest.approx(2 * p[0] - p[1] + 0.5 * p[2], abs=tol)
        np.testing.assert_allclose(np.asarray(jax.grad(fl)(jnp.asarray(p))), [2.0, -1.0, 0.5], atol=2 * tol)
    for extra in (0.5, 3.0, 20.0):
        p = jnp.asarray(edge + [extra, 0.0, 0.0])
        assert float(f(p)) == pytest.approx(float(f(jnp.asarray(edge))) + extra, abs=1e-9)
        g = np.asarray(jax.grad(f)(p))
        assert g[0] == pytest.approx(1.0, abs=1e-9) and np.all(np.isfinite(g))
    assert np.all(np.isfinite(np.asarray(jax.grad(f)(jnp.asarray(edge)))))


def test_jit_equals_eager_and_float32_close_to_float64():
    grid = sphere_grid()
    f64 = sampler(spline_field(grid, np.float64))
    pts = jnp.asarray(np.random.default_rng(3).uniform(-7, 7, size=(50, 3)))
    eager = np.asarray(jax.vmap(f64)(pts))
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(f64))(pts)), eager, rtol=1e-12, atol=1e-12)
    f32 = sampler(spline_field(grid, np.float32))
    got = np.asarray(jax.vmap(f32)(pts.astype(jnp.float32)))
    np.testing.assert_allclose(got, eager, atol=1e-4)


def test_from_a_mesh_the_spline_reads_the_distance_to_the_surface():
    """build_sdf of a closed icosphere, then the spline: within the narrow band it reads the
    distance to the triangles (here against the sphere, up to the tessellation's sag)."""
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.creation.icosphere(subdivisions=4, radius=8.0)
    grid = build_sdf(m.vertices, m.faces, spacing_mm=0.5, band_mm=3.0)
    f = sampler(spline_field(grid, np.float64))
    rng = np.random.default_rng(4)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(6.5, 9.5, size=(200, 1))
    val = np.asarray(jax.vmap(f)(jnp.asarray(d * r)))
    sag = 8.0 * (1 - np.cos(np.pi / (5 * 2**4)))  # about the largest gap between a flat face and the sphere
    np.testing.assert_allclose(val, r[:, 0] - 8.0, atol=sag + 0.02)
