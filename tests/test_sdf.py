"""The narrow-band signed distance field (jaxcath.fields.sdf) against closed forms.

Two closed surfaces with known signed distances: a sphere of radius 10 mm (an icosphere, its
vertices on the sphere) and a capped cylinder of radius 6 mm, axis z, |z| <= 15 mm (a 64-gon
prism, its vertices on the circle). Both are inscribed, so the mesh lies inside the analytic
surface by at most its sagitta, which the tolerances include. The cylinder's side triangles
span its whole height, so the fast inside/outside path (a shell around the vertices plus
connected components) ray-casts every voxel there; the sphere's small triangles exercise the
components. Float64 comes from tests/conftest.py (``jax_enable_x64``, once for the suite).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxcath.fields.sdf import SdfGrid, build_sdf, inside_voxels, sample_sdf, sdf_penetration
from jaxcath.meshes.scene import AortaScene

R_SPHERE = 10.0
R_TUBE, H_TUBE = 6.0, 30.0
SPACING, BAND = 0.5, 3.0
#: how much the distance transform can overestimate: up to a voxel on smooth walls, up to
#: sqrt(3) voxels past a sharp edge (the nearest voxel on the other side lies diagonally)
EDT_SLACK = np.sqrt(3.0) * SPACING
#: trilinear interpolation across the cylinder's ridge (inside, where max(dr, dz) kinks) and
#: around its rims (outside): up to about h / 4 in the worst cell, h = SPACING
KINK = 0.35 * SPACING


def interp_tol(name, tess):
    """Sampling error bound where every corner of the cell is exact: the tessellation plus
    trilinear interpolation (O(h^2 / R) on the smooth sphere, the kinks on the cylinder)."""
    return tess + (SPACING**2 / R_SPHERE if name == "sphere" else KINK)


def sphere_sd(p):
    return np.linalg.norm(p, axis=-1) - R_SPHERE


def tube_sd(p):
    """Signed distance to the capped cylinder r <= R_TUBE, |z| <= H_TUBE / 2."""
    dr = np.hypot(p[..., 0], p[..., 1]) - R_TUBE
    dz = np.abs(p[..., 2]) - H_TUBE / 2
    return np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0)) + np.minimum(np.maximum(dr, dz), 0.0)


def sagitta(mesh, sd):
    """How far the inscribed mesh lies inside the analytic surface at most (mm): the deepest of
    the faces' centroids, the edges' midpoints and the feet of the perpendiculars from the
    origin onto the faces' planes (on both meshes those feet lie on their faces)."""
    n = mesh.face_normals
    feet = n * np.sum(n * mesh.vertices[mesh.faces[:, 0]], axis=1, keepdims=True)
    pts = np.concatenate([mesh.triangles_center, mesh.vertices[mesh.edges_unique].mean(axis=1), feet])
    return float(-sd(pts).min())


@pytest.fixture(scope="module", params=["sphere", "tube"])
def shape(request):
    if request.param == "sphere":
        mesh, sd = trimesh.creation.icosphere(subdivisions=4, radius=R_SPHERE), sphere_sd
    else:
        mesh, sd = trimesh.creation.cylinder(radius=R_TUBE, height=H_TUBE, sections=64), tube_sd
    assert mesh.is_watertight and mesh.is_winding_consistent
    grid = build_sdf(mesh.vertices, mesh.faces, spacing_mm=SPACING, band_mm=BAND)
    return request.param, mesh, sd, grid, sagitta(mesh, sd) + 1e-4


def centres_of(grid: SdfGrid):
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in grid.values.shape], indexing="ij"), axis=-1)
    return grid.origin + grid.spacing * idx


# compiled once per shape (op-by-op dispatch would dominate the file's time); jit equals eager
# is checked on its own below
_sample = jax.jit(sample_sdf)
_penetration = jax.jit(sdf_penetration, static_argnums=5)


def sample(grid, pts, dtype=jnp.float64):
    return np.asarray(_sample(jnp.asarray(grid.values), grid.origin, grid.spacing, jnp.asarray(pts, dtype)))


def band_points(sd, n, lo, hi, rng, box):
    """n random points with lo <= sd <= hi, drawn uniformly in box (2, 3)."""
    out = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform(box[0], box[1], size=(20 * n, 3))
        d = sd(p)
        out.append(p[(d >= lo) & (d <= hi)])
    return np.concatenate(out)[:n]


def box_of(grid):
    return np.stack([grid.origin, grid.origin + grid.spacing * (np.array(grid.values.shape) - 1)])


# ----------------------------------------------------------------------------- the grid


def test_grid_layout(shape):
    _, mesh, _, grid, _ = shape
    assert isinstance(grid, SdfGrid) and grid.values.dtype == np.float32 and grid.values.ndim == 3
    assert grid.spacing == SPACING and grid.band_mm == BAND
    margin = BAND + 2 * SPACING  # the default
    np.testing.assert_allclose(grid.origin, mesh.vertices.min(axis=0) - margin)
    far = box_of(grid)[1]
    assert np.all(far >= mesh.vertices.max(axis=0) + margin - 1e-9)
    assert np.all(far < mesh.vertices.max(axis=0) + margin + SPACING)


def test_inside_voxels_equals_ray_casting_every_voxel(shape):
    _, mesh, _, grid, _ = shape
    scene = AortaScene(mesh.vertices, mesh.faces)
    centres = centres_of(grid).astype(np.float32)
    fast = inside_voxels(scene, centres, mesh.vertices, mesh.faces, grid.origin, grid.spacing)
    every = ~scene.outside(centres.reshape(-1, 3)).reshape(fast.shape)
    assert fast.any() and np.array_equal(fast, every)
    assert np.array_equal(np.signbit(grid.values), every)  # -0.0 on a voxel centre on the wall


def test_voxel_values_exact_in_band_and_monotone_beyond(shape):
    _, _, sd, grid, tess = shape
    d = sd(centres_of(grid))
    v = grid.values.astype(np.float64)
    # within the band, less the distance transform's overestimate (up to sqrt(3) voxels, at
    # the cylinder's rims): the exact distance to the triangles, which is the analytic one up
    # to the tessellation
    near = np.abs(d) <= BAND - EDT_SLACK
    assert near.sum() > 1000
    np.testing.assert_allclose(v[near], d[near], atol=tess + 1e-5)
    # beyond it: the distance transform, at least band_mm in magnitude, never less than the
    # true distance and at most sqrt(3) voxels more
    assert np.all(np.abs(v[np.abs(d) > BAND + tess]) >= BAND)
    far = np.abs(v) > BAND
    assert far.sum() > 1000
    excess = np.abs(v[far]) - np.abs(d[far])
    assert excess.min() >= -tess - 1e-5 and excess.max() <= EDT_SLACK


# ----------------------------------------------------------------------------- sampling


def test_sampled_sdf_matches_closed_form_in_band(shape):
    name, _, sd, grid, tess = shape
    rng = np.random.default_rng(0)
    deep = BAND - EDT_SLACK - np.sqrt(3.0) / 2 * SPACING  # every corner of the cell is exact
    for lo, hi in ((-BAND, -0.05), (0.05, BAND)):  # inside, outside
        p = band_points(sd, 2000, lo, hi, rng, box_of(grid))
        d = sd(p)
        err = np.abs(sample(grid, p) - d)
        assert err.max() <= tess + EDT_SLACK  # anywhere in the band
        inner = np.abs(d) <= deep
        assert inner.sum() > 500
        assert err[inner].max() <= min(interp_tol(name, tess), 0.05 * (R_SPHERE if name == "sphere" else R_TUBE))
        if name == "tube":  # the kinks cost only near the rims
            assert np.median(err[inner]) <= tess + 0.01


def test_sign_right_on_random_sample(shape):
    name, _, sd, grid, tess = shape
    rng = np.random.default_rng(1)
    box = box_of(grid)
    p = rng.uniform(box[0], box[1], size=(30_000, 3))
    d = sd(p)
    s = sample(grid, p)
    clear = np.abs(d) > interp_tol(name, tess)  # a point (nearly) on the wall may read either sign
    assert clear.mean() > 0.95
    assert np.all(np.sign(s[clear]) == np.sign(d[clear]))


def numpy_trilinear(values, origin, spacing, p):
    """Brute force, one point at a time: clamp into the grid, find the cell, weight its 8 corners."""
    shape = np.array(values.shape)
    out = np.empty(len(p))
    for n, x in enumerate(p):
        g = np.clip((x - origin) / spacing, 0.0, shape - 1)
        i = np.minimum(np.floor(g).astype(int), shape - 2)
        f = g - i
        acc = 0.0
        for c in itertools.product((0, 1), repeat=3):
            w = np.prod([f[k] if c[k] else 1 - f[k] for k in range(3)])
            acc += w * float(values[i[0] + c[0], i[1] + c[1], i[2] + c[2]])
        out[n] = acc
    return out


def test_trilinear_equals_numpy_twin(shape):
    _, _, _, grid, _ = shape
    rng = np.random.default_rng(2)
    box = box_of(grid)
    pad = np.array([5.0, 5.0, 5.0])
    p = rng.uniform(box[0] - pad, box[1] + pad, size=(300, 3))  # some beyond the grid (clamped)
    nodes = grid.origin + grid.spacing * np.array([[0, 0, 0], [3, 4, 5], np.array(grid.values.shape) - 1])
    p = np.concatenate([p, nodes, box[1][None] + 0.3])
    np.testing.assert_allclose(
        sample(grid, p), numpy_trilinear(grid.values, grid.origin, grid.spacing, p), rtol=0, atol=1e-10
    )
    # on a voxel centre, the voxel's value
    np.testing.assert_allclose(sample(grid, nodes[1:2]), grid.values[3, 4, 5], rtol=0, atol=1e-10)


@pytest.mark.slow
def test_dtype_follows_points(shape):
    _, _, _, grid, _ = shape
    p = np.array([[0.3, -0.2, 1.0], [2.0, 1.0, -3.0]])
    s32 = sample_sdf(jnp.asarray(grid.values), grid.origin, grid.spacing, jnp.asarray(p, jnp.float32))
    s64 = sample_sdf(jnp.asarray(grid.values), grid.origin, grid.spacing, jnp.asarray(p, jnp.float64))
    assert s32.dtype == jnp.float32 and s64.dtype == jnp.float64 and s32.shape == (2,)
    np.testing.assert_allclose(np.asarray(s32), np.asarray(s64), atol=1e-4)
    pen = sdf_penetration(
        jnp.asarray(grid.values), grid.origin, grid.spacing, jnp.asarray(p, jnp.float32), jnp.ones(2, bool)
    )
    assert pen.dtype == jnp.float32 and pen.shape == ()


@pytest.mark.slow
def test_jit_equals_eager(shape):
    _, _, _, grid, _ = shape
    rng = np.random.default_rng(3)
    box = box_of(grid)
    p = jnp.asarray(rng.uniform(box[0], box[1], size=(7, 50, 3)))
    m = jnp.asarray(rng.uniform(size=(7, 50)) < 0.8)
    vals, o, h = jnp.asarray(grid.values), jnp.asarray(grid.origin), jnp.asarray(grid.spacing)
    np.testing.assert_allclose(
        np.asarray(jax.jit(sample_sdf)(vals, o, h, p)), np.asarray(sample_sdf(vals, o, h, p)), rtol=1e-12, atol=1e-12
    )
    for k in (None, 4.0):
        eager = sdf_penetration(vals, o, h, p, m, k)
        jitted = jax.jit(lambda v, o, h, p, m, k=k: sdf_penetration(v, o, h, p, m, k))(vals, o, h, p, m)
        np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_vmap_equals_loop(shape):
    _, _, _, grid, _ = shape
    rng = np.random.default_rng(4)
    box = box_of(grid)
    p = jnp.asarray(rng.uniform(box[0], box[1], size=(6, 40, 3)))
    m = jnp.asarray(rng.uniform(size=(6, 40)) < 0.7)
    vals = jnp.asarray(grid.values)
    for k in (None, 8.0):
        one = lambda pp, mm, k=k: sdf_penetration(vals, grid.origin, grid.spacing, pp, mm, k)
        loop = np.array([float(jax.jit(one)(p[i], m[i])) for i in range(len(p))])
        np.testing.assert_allclose(np.asarray(jax.vmap(one)(p, m)), loop, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(jax.jit(one)(p, m)), loop, rtol=1e-12, atol=1e-12)  # batch axes
    loop = np.stack([sample(grid, p[i]) for i in range(len(p))])
    vs = jax.vmap(lambda pp: sample_sdf(vals, grid.origin, grid.spacing, pp))(p)
    np.testing.assert_allclose(np.asarray(vs), loop, rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- eq. (10) surrogate


@pytest.mark.slow
def test_penetration_zero_inside_and_closed_form_outside(shape):
    name, _, sd, grid, tess = shape
    rng = np.random.default_rng(5)
    vals = jnp.asarray(grid.values)
    inside = band_points(sd, 500, -BAND - 4.0, -0.05, rng, box_of(grid))
    pen = _penetration(vals, grid.origin, grid.spacing, jnp.asarray(inside), jnp.ones(len(inside), bool))
    assert float(pen) == 0.0
    deep = BAND - EDT_SLACK - np.sqrt(3.0) / 2 * SPACING
    outside = band_points(sd, 200, 0.2, deep, rng, box_of(grid))
    pts = jnp.asarray(np.concatenate([outside, inside[:100]]))
    pen = float(_penetration(vals, grid.origin, grid.spacing, pts, jnp.ones(len(pts), bool)))
    d = sd(outside)
    ref = float(np.sum(d**2))
    tol = interp_tol(name, tess)  # per point, so |sum s^2 - sum d^2| <= sum (2 d tol + tol^2)
    assert abs(pen - ref) <= float(np.sum(2 * d * tol + tol**2))
    assert pen == pytest.approx(ref, rel=0.05)
    # masked-out points add nothing, whatever they hold
    junk = pts.at[:5].set(jnp.nan)
    mask = jnp.ones(len(pts), bool).at[:5].set(False)
    pen5 = float(_penetration(vals, grid.origin, grid.spacing, junk, mask))
    five = jnp.asarray(np.asarray(pts)[:5])
    assert pen5 == pytest.approx(
        pen - float(_penetration(vals, grid.origin, grid.spacing, five, jnp.ones(5, bool))), rel=1e-9
    )
    # the smooth form lies above the hard one and approaches it
    soft = [
        float(_penetration(vals, grid.origin, grid.spacing, pts, jnp.ones(len(pts), bool), k))
        for k in (2.0, 20.0, 200.0)
    ]
    assert soft[0] > soft[1] > soft[2] > pen
    assert soft[2] == pytest.approx(pen, rel=1e-3)


def _cell_interior_points(grid, rng, sd, n, lo, hi, margin=0.05):
    """Points whose grid fractions keep ``margin`` away from cell faces (finite differences
    do not straddle the interpolant's kinks)."""
    p = band_points(sd, 20 * n, lo, hi, rng, box_of(grid))
    f = np.mod((p - grid.origin) / grid.spacing, 1.0)
    return p[np.all((f > margin) & (f < 1 - margin), axis=1)][:n]


@pytest.mark.parametrize("sharpness", [None, 3.0])
def test_gradient_matches_central_differences(shape, sharpness):
    _, _, sd, grid, _ = shape
    rng = np.random.default_rng(6)
    p = np.concatenate(
        [
            _cell_interior_points(grid, rng, sd, 6, 0.3, BAND - 0.5),  # outside
            _cell_interior_points(grid, rng, sd, 4, -BAND + 0.5, -0.3),
        ]
    )  # inside
    mask = np.ones(len(p), bool)
    vals = jnp.asarray(grid.values, jnp.float64)
    f = jax.jit(lambda x: sdf_penetration(vals, grid.origin, grid.spacing, x, jnp.asarray(mask), sharpness))
    x = jnp.asarray(p, jnp.float64)
    g = np.asarray(jax.grad(f)(x))
    eps = 1e-5
    fd = np.zeros_like(p)
    for i in range(len(p)):
        for k in range(3):
            e = np.zeros_like(p)
            e[i, k] = eps
            fd[i, k] = (float(f(x + e)) - float(f(x - e))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)
    assert np.abs(g[:6]).max() > 0.1  # outside points pull back towards the wall
    if sharpness is None:
        assert np.all(g[6:] == 0.0)


def test_gradient_finite_everywhere(shape):
    _, _, _, grid, _ = shape
    box = box_of(grid)
    nodes = grid.origin + grid.spacing * np.array([[0, 0, 0], [5, 6, 7], np.array(grid.values.shape) - 1])
    faces = nodes[1] + np.array([[0.5 * SPACING, 0.0, 0.25 * SPACING]])
    p = np.concatenate([nodes, faces, box[0][None] - 30.0, box[1][None] + 30.0, [[np.nan, 0.0, 1.0]]])
    mask = np.ones(len(p), bool)
    mask[-1] = False  # a NaN padding vertex, masked out
    vals = jnp.asarray(grid.values)
    for k in (None, 5.0):
        g = np.asarray(
            jax.jit(jax.grad(lambda x, k=k: sdf_penetration(vals, grid.origin, grid.spacing, x, jnp.asarray(mask), k)))(
                jnp.asarray(p)
            )
        )
        assert np.all(np.isfinite(g))
        assert np.all(g[-1] == 0.0)
        assert np.all(g[-3:-1] == 0.0)  # clamped beyond the grid: no gradient across its edge
    gs = jax.jit(jax.grad(lambda x: jnp.sum(sample_sdf(vals, grid.origin, grid.spacing, x))))(jnp.asarray(p[:-1]))
    assert np.all(np.isfinite(np.asarray(gs)))


def test_build_rejects_bad_spacing():
    m = trimesh.creation.icosphere(subdivisions=1, radius=2.0)
    for bad in (dict(spacing_mm=0.0), dict(band_mm=-1.0), dict(margin_mm=-0.5)):
        with pytest.raises(ValueError, match="spacing_mm > 0"):
            build_sdf(m.vertices, m.faces, **bad)
