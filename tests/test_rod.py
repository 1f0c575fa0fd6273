"""The elastic rod (jaxcath.mechanics) against closed-form answers: the elastica of a cantilever
under a dead tip load (Bisshopp & Drucker 1945), an end moment closing the rod into a circle,
Euler buckling of a clamped-free column, an unloaded rod with rest curvature; and the solver's
pieces: the block-tridiagonal solve, the assembled Hessian, the gradient, jit, vmap, a NaN
lane, no recompile, and the ``jaxcath rod`` command."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import run_cli
from scipy.optimize import brentq
from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc

from jaxcath.catheter.kinematics import arc_position
from jaxcath.mechanics import NewtonOptions, RodStatus, banded, newton, solve, solve_rods, uniform_rod
from jaxcath.mechanics import rod as rodm

L, EI = 100.0, 100.0  # mm, N mm^2
ALPHAS = (1.0, 2.0, 5.0, 10.0)
STEPS = np.arange(1, 11) / 10  # one load-step count for every case: one compiled program per node count


def elastica(alpha: float) -> tuple[float, float]:
    """Tip of a clamped cantilever under a dead load P perpendicular to the clamped tangent,
    ``alpha = P L^2 / EI``: (axial projection x / L, deflection delta / L), from the elliptic
    integrals (Bisshopp & Drucker 1945): ``sqrt(alpha) = K(k) - F(psi0, k)`` with
    ``k^2 = (1 + sin theta0) / 2``, ``sin psi0 = 1 / (sqrt(2) k)``, theta0 the tip angle;
    ``x / L = sqrt(2 sin theta0 / alpha)``, ``delta / L = 1 - 2 (E(k) - E(psi0, k)) / sqrt(alpha)``."""

    def parts(theta0):
        m = (1 + np.sin(theta0)) / 2  # k^2 (scipy's parameter)
        psi0 = np.arcsin(1 / np.sqrt(2 * m))
        return m, psi0

    def residual(theta0):
        m, psi0 = parts(theta0)
        return ellipk(m) - ellipkinc(psi0, m) - np.sqrt(alpha)

    theta0 = brentq(residual, 1e-9, np.pi / 2 - 1e-12, xtol=1e-15)
    m, psi0 = parts(theta0)
    x = np.sqrt(2 * np.sin(theta0) / alpha)
    delta = 1 - 2 * (ellipe(m) - ellipeinc(psi0, m)) / np.sqrt(alpha)
    return float(x), float(delta)


def _stack(params_list):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *params_list)


NODES = 51  # the default node count of the case file's example
PCR = np.pi**2 * EI / (4 * L**2)  # Euler: a clamped-free column
REST_K = np.array([np.pi / L * 0.8, 0.3 * np.pi / L])  # (k_n, k_b), 1/mm
REST_NORMAL = np.array([0.0, 0.6, 0.8])
#: Every closed-form case as one lane of one batch (one compiled program): name -> uniform_rod's
#: keywords. The loads and the rest curvature are reached in the 10 load steps of STEPS.
CASES = {
    **{f"cantilever {a:g}": dict(tip_force=(0.0, -a * EI / L**2, 0.0)) for a in ALPHAS},
    "ring": dict(tip_moment=(0.0, 0.0, 2 * np.pi * EI / L)),
    "arc": dict(rest_curvature=tuple(REST_K), base_normal=tuple(REST_NORMAL), base_position=(1.0, 2.0, 3.0)),
    "unloaded": dict(),
    "column 0.97": dict(tip_force=(-0.97 * PCR, 0.0, 0.0)),
    "column 1.03": dict(tip_force=(-1.03 * PCR, 0.0, 0.0)),
    "imperfect column 1.03": dict(tip_force=(-1.03 * PCR, 1e-4 * PCR, 0.0)),
}


def cantilevers(nodes: int, alphas=ALPHAS, dtype=jnp.float64):
    """The cantilevers of ``alphas`` as one batch of lanes: (shape, solution)."""
    rods = [uniform_rod(nodes, L, EI, tip_force=(0.0, -a * EI / L**2, 0.0), dtype=dtype) for a in alphas]
    shape = rods[0][0]
    sol = solve_rods(shape, _stack([p for _, p in rods]), NewtonOptions(), jnp.asarray(STEPS, dtype))
    return shape, sol


def _tip_errors(sol) -> np.ndarray:
    """(len(ALPHAS), 2): |tip x - elastica|, |tip deflection - elastica|, relative to L."""
    assert np.all(np.asarray(sol.status) == RodStatus.CONVERGED), sol.status
    tip = np.asarray(sol.x[:, -1])
    ref = np.array([elastica(a) for a in ALPHAS])
    return np.abs(np.stack([tip[:, 0] / L, -tip[:, 1] / L], axis=1) - ref)


@pytest.fixture(scope="module")
def cases():
    """name -> (params, the lane's RodSolution) for :data:`CASES`, solved as one batch."""
    rods = {name: uniform_rod(NODES, L, EI, **kw) for name, kw in CASES.items()}
    shape = next(iter(rods.values()))[0]
    sol = solve_rods(shape, _stack([p for _, p in rods.values()]), NewtonOptions(), jnp.asarray(STEPS))
    lane = lambda i: jax.tree_util.tree_map(lambda a: a[i], sol)
    return shape, {name: (p, lane(i)) for i, (name, (_, p)) in enumerate(rods.items())}


def test_elastica_reference_is_the_small_load_limit_and_the_published_value():
    x, d = elastica(1e-4)
    assert abs(d - 1e-4 / 3) < 1e-8 and abs(x - 1) < 1e-8  # linear beam: P L^3 / (3 EI)
    assert abs(elastica(1.0)[1] - 0.30172) < 1e-4  # Bisshopp & Drucker's table


def test_cantilever_matches_the_elastica_at_the_default_node_count(cases):
    _, by_name = cases
    sol = _stack([by_name[f"cantilever {a:g}"][1] for a in ALPHAS])
    err = _tip_errors(sol)
    assert err.max() < 0.005, err  # 0.5% of L (measured: 3.6e-4 at alpha = 10)


@pytest.mark.slow
def test_cantilever_error_falls_at_second_order(cases):
    _, by_name = cases
    err51 = _tip_errors(_stack([by_name[f"cantilever {a:g}"][1] for a in ALPHAS])).max()
    errs = [_tip_errors(cantilevers(26)[1]).max(), err51, _tip_errors(cantilevers(101)[1]).max()]
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(order > 1.5), (errs, order)


def test_end_moment_closes_the_rod_into_a_circle(cases):
    _, by_name = cases
    params, sol = by_name["ring"]
    # the ring is an equilibrium, but under a moment about a fixed axis (the potential of the sum
    # of the turning angles projected on the plane orthogonal to it) a planar rod whose tip has
    # turned past 90 degrees is unstable out of its plane (tilting the plane turns the projected
    # tip further): a saddle, which Newton's indefinite step still converges to, and says so
    assert int(sol.status) == RodStatus.UNSTABLE
    assert float(sol.grad_norm) < 1e-8
    x = np.asarray(sol.x)
    assert np.linalg.norm(x[-1]) < 0.01 * L
    e = np.diff(x, axis=0)
    cos = np.sum(e[:-1] * e[1:], 1) / np.linalg.norm(e[:-1], axis=1) / np.linalg.norm(e[1:], axis=1)
    turn = np.arccos(np.clip(cos, -1, 1))
    assert np.allclose(turn / float(params.rest_length[0]), 2 * np.pi / L, rtol=0.01)
    assert np.all(np.abs(x[:, 2]) < 1e-9)  # planar, about the moment's axis


def test_euler_buckling_load_of_a_clamped_free_column(cases):
    shape, by_name = cases
    for name, status in (("column 0.97", RodStatus.CONVERGED), ("column 1.03", RodStatus.UNSTABLE)):
        p, sol = by_name[name]
        assert int(sol.status) == status, name
        assert np.abs(np.asarray(sol.x)[:, 1:]).max() < 1e-9  # straight
        H = banded.fix(newton.hessian(sol.q, p, sol.frames), shape.free)
        f = banded.factor(*banded.pair_blocks(H))
        # isotropic: above the load the column is unstable in both bending planes
        assert bool(f.ok) is (status == RodStatus.CONVERGED) and int(f.negative) == (0 if f.ok else 2)
    # a tiny imperfection buckles it: a stable, bent equilibrium
    _, sol = by_name["imperfect column 1.03"]
    assert int(sol.status) == RodStatus.CONVERGED and float(sol.x[-1, 1]) > 0.05 * L


def test_rest_curvature_gives_the_catheters_arc(cases):
    _, by_name = cases
    params, sol = by_name["arc"]
    assert int(sol.status) == RodStatus.CONVERGED
    tangent = np.array([1.0, 0.0, 0.0])
    s = np.asarray(rodm.node_arc_length(params.rest_length))[1:]
    local = np.asarray(jax.vmap(lambda si: arc_position(si, jnp.asarray(REST_K)))(jnp.asarray(s)))
    frame = np.stack([tangent, REST_NORMAL, np.cross(tangent, REST_NORMAL)])  # (t, normal, t x normal)
    arc = np.array([1.0, 2.0, 3.0]) + local @ frame
    assert np.abs(np.asarray(sol.x)[1:] - arc).max() < 1e-3 * L


def test_straight_unloaded_rod_converges_at_once(cases):
    _, by_name = cases
    _, sol = by_name["unloaded"]
    assert int(sol.status) == RodStatus.CONVERGED and int(sol.iterations) <= 1


def _random_banded(K: int, seed: int = 0) -> banded.Banded:
    rng = np.random.default_rng(seed)
    S = K - 2
    h = np.zeros((S, 12, 12))
    for s in range(S):
        a = rng.normal(size=(12, 12))
        h[s] = a @ a.T
    index = np.stack([np.arange(S), np.arange(1, S + 1), np.arange(2, S + 2)], axis=1)
    H = banded.assemble(jnp.asarray(h.reshape(S, 3, 4, 3, 4)), index, K)
    return H._replace(d0=H.d0 + jnp.eye(4)[None])


@pytest.mark.parametrize("K", [3, 4, 7, 10])
def test_block_tridiagonal_solve_equals_the_dense_solve(K):
    H = _random_banded(K)
    D, B = banded.pair_blocks(H)
    dense = banded.dense_banded(H)
    assert np.allclose(banded.dense_pairs(D, B)[: 4 * K, : 4 * K], dense)
    b = np.random.default_rng(1).normal(size=(K, 4))
    f = banded.factor(D, B)
    x = banded.unpair_vector(banded.solve_factored(f, banded.pair_vector(jnp.asarray(b))), K)
    assert bool(f.ok) and int(f.negative) == 0
    assert np.allclose(np.asarray(x), np.linalg.solve(dense, b.reshape(-1)).reshape(K, 4), rtol=1e-9, atol=1e-11)
    assert np.allclose(
        banded.solve_dense(D, B, banded.pair_vector(jnp.asarray(b))).reshape(-1)[: 4 * K], np.asarray(x).reshape(-1)
    )
    # an indefinite matrix: reported (its number of negative eigenvalues), and still solved
    H2 = H._replace(d0=H.d0.at[K // 2].add(-1e4 * jnp.eye(4)))
    f2 = banded.factor(*banded.pair_blocks(H2))
    dense2 = banded.dense_banded(H2)
    assert not bool(f2.ok) and int(f2.negative) == int(np.sum(np.linalg.eigvalsh(dense2) < 0)) > 0
    x2 = banded.unpair_vector(banded.solve_factored(f2, banded.pair_vector(jnp.asarray(b))), K)
    assert np.allclose(np.asarray(x2).reshape(-1), np.linalg.solve(dense2, b.reshape(-1)), rtol=1e-8, atol=1e-12)


def _bent(nodes: int = 7, seed: int = 0):
    """A rod with rest curvature and both loads, at a perturbed (bent and twisted) pose, its
    frames those of the straight rod transported to it."""
    shape, params = uniform_rod(
        nodes, 30.0, 5.0, rest_curvature=(0.02, -0.01), tip_force=(0.1, -0.2, 0.05), tip_moment=(0.3, 0.2, 1.0)
    )
    q, frames = rodm.straight(shape, params)
    dq = np.random.default_rng(seed).normal(size=q.shape) * np.array([1.0, 1.0, 1.0, 0.2])
    q = rodm.clamp(q + jnp.asarray(dq), params)
    return shape, params, q, rodm.update_frames(q, frames)


def contact_like(x, node_data):
    """A per-node energy of the kind wall contact adds (a smooth well); ``node_data`` is
    ``(per_node, shared)``, as the solver passes it."""
    data, scale = node_data
    return 0.5 * data[0] * jnp.sum((x - data[1:]) ** 2) + scale * jnp.sum(jnp.sin(x)) ** 2


def test_assembled_hessian_equals_the_dense_hessian_of_the_energy():
    shape, params, q, frames = _bent()
    data = (jnp.asarray(np.random.default_rng(2).normal(size=(shape.nodes, 4))), jnp.asarray(0.1))
    full = jax.jit(jax.hessian(rodm.energy), static_argnums=4)(q, params, frames, 1.0, contact_like, data)
    full = full.reshape(4 * shape.nodes, -1)
    H = jax.jit(newton.hessian, static_argnums=4)(q, params, frames, 1.0, contact_like, data)
    assert np.allclose(banded.dense_banded(H), np.asarray(full), rtol=1e-9, atol=1e-9 * np.abs(full).max())


def test_gradient_matches_finite_differences_and_is_finite_when_straight():
    shape, params, q, frames = _bent()
    grad, en = jax.jit(newton.gradient), jax.jit(rodm.energy)
    E, g = grad(q, params, frames)
    rng = np.random.default_rng(3)
    for _ in range(3):
        v = jnp.asarray(rng.normal(size=q.shape))
        eps = 1e-6
        fd = (en(q + eps * v, params, frames) - en(q - eps * v, params, frames)) / (2 * eps)
        assert abs(float(fd) - float(jnp.sum(g * v))) < 1e-6 * (1 + abs(float(fd)))
    # straight, untwisted, no moment: zero curvature everywhere, every derivative finite
    zero = jnp.zeros(3)
    params = params._replace(tip_moment=zero, tip_force=zero, rest_curvature=jnp.zeros_like(params.rest_curvature))
    q, frames = rodm.straight(shape, params)
    assert np.all(np.isfinite(np.asarray(grad(q, params, frames)[1])))
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.jit(newton.hessian)(q, params, frames))


def test_retraction_is_the_step_to_first_order_and_keeps_lengths_under_rotation():
    shape, params, q, frames = _bent()
    d = jnp.asarray(np.random.default_rng(4).normal(size=q.shape)) * jnp.asarray(shape.free, q.dtype)
    gap = [float(jnp.abs(newton.retract(q, e * d) - (q + e * d)).max()) for e in (1e-3, 1e-4)]
    assert gap[1] < gap[0] / 50  # second order in the step
    # a large step of the tip orthogonal to its edge turns the edge without stretching it (q + d
    # would stretch it by sqrt(1 + 0.5^2) - 1 = 12%)
    x = q[:, :3]
    e = x[-1] - x[-2]
    side = jnp.cross(e, jnp.asarray([0.3, -0.2, 0.9]))
    side = 0.5 * jnp.linalg.norm(e) * side / jnp.linalg.norm(side)
    moved = newton.retract(q, jnp.zeros_like(q).at[-1, :3].set(side))
    lengths = lambda q: jnp.linalg.norm(q[1:, :3] - q[:-1, :3], axis=1)
    assert np.allclose(np.asarray(lengths(moved)), np.asarray(lengths(q)), rtol=1e-12)


def _small_lanes():
    rods = [
        uniform_rod(8, 20.0, 2.0, tip_force=(0.0, -f, 0.002), tip_moment=(0.0, 0.0, 0.05)) for f in (0.005, 0.01, 0.02)
    ]
    return rods[0][0], [p for _, p in rods]


@pytest.mark.slow
def test_jit_equals_eager():
    shape, ps = _small_lanes()
    fr = jnp.asarray([0.5, 1.0])
    jitted = solve_rods(shape, _stack(ps[:1]), NewtonOptions(), fr)
    with jax.disable_jit():
        eager = solve(shape, ps[0], NewtonOptions(), fr)
    assert int(eager.status) == int(jitted.status[0]) == RodStatus.CONVERGED
    assert np.allclose(np.asarray(eager.q), np.asarray(jitted.q[0]), atol=1e-9)


def test_vmap_equals_a_loop_and_a_nan_lane_fails_alone():
    shape, ps = _small_lanes()
    fr = jnp.asarray([0.5, 1.0])
    batch = solve_rods(shape, _stack(ps), NewtonOptions(), fr)
    for i, p in enumerate(ps):
        one = solve_rods(shape, _stack([p]), NewtonOptions(), fr)
        assert int(one.status[0]) == int(batch.status[i]) == RodStatus.CONVERGED
        assert np.allclose(np.asarray(one.q[0]), np.asarray(batch.q[i]), atol=1e-10)
    bad = ps[1]._replace(tip_force=jnp.asarray([0.0, np.nan, 0.0]))
    mixed = solve_rods(shape, _stack([ps[0], bad, ps[2]]), NewtonOptions(), fr)
    assert list(np.asarray(mixed.status)) == [RodStatus.CONVERGED, RodStatus.NON_FINITE, RodStatus.CONVERGED]
    assert np.allclose(np.asarray(mixed.q)[[0, 2]], np.asarray(batch.q)[[0, 2]], atol=1e-10)


def test_no_recompile_for_other_numbers():
    shape, ps = _small_lanes()
    fr = jnp.asarray([0.5, 1.0])
    solve_rods(shape, _stack(ps), NewtonOptions(), fr)
    size = solve_rods._cache_size()
    other = [p._replace(EI=p.EI * 1.7, tip_force=p.tip_force * 0.3) for p in ps]
    sol = solve_rods(shape, _stack(other), NewtonOptions(), fr * 0.9)
    assert solve_rods._cache_size() == size
    assert np.all(np.asarray(sol.status) == RodStatus.CONVERGED)


@pytest.mark.slow
def test_float32_cantilever():
    shape, sol = cantilevers(26, alphas=(2.0,), dtype=jnp.float32)
    assert sol.q.dtype == jnp.float32 and int(sol.status[0]) == RodStatus.CONVERGED
    x, d = elastica(2.0)
    tip = np.asarray(sol.x[0, -1])
    assert abs(tip[0] / L - x) < 0.01 and abs(-tip[1] / L - d) < 0.01


CASE = """
[rod]
length_mm = 50.0
EI_Nmm2 = 20.0
nodes = 21

[base]
position_mm = [1.0, 2.0, 3.0]
tangent = [0.0, 0.0, 1.0]
normal = [1.0, 0.0, 0.0]

[load]
tip_force_N = [-0.008, 0.0, 0.0]
"""


def test_cli_writes_the_nodes(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(CASE)
    out = tmp_path / "out.csv"
    rc, stdout, stderr = run_cli(["rod", str(case), "-o", str(out)])
    assert rc == 0, stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "s_mm,x,y,z,contact_force_N" and len(lines) == 1 + 21
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.allclose(table[:, 4], 0) and abs(table[-1, 0] - 50.0) < 1e-9
    assert table[-1, 1] < 1.0  # bent towards -x (the base is at x = 1)
    assert "converged" in stdout and "tip (" in stdout


@pytest.mark.parametrize(
    "edit, fragment",
    [
        (("length_mm = 50.0", "lenght_mm = 50.0"), "unknown key 'rod.lenght_mm' (did you mean 'rod.length_mm'?)"),
        (("[load]", "[loads]"), "unknown table '[loads]' (did you mean '[load]'?)"),
        (("nodes = 21", "nodes = 2"), "rod.nodes must be between 3"),
        (("EI_Nmm2 = 20.0", "EI_Nmm2 = nan"), "rod.EI_Nmm2 must be finite"),
        (("EI_Nmm2 = 20.0", 'EI_Nmm2 = "stiff"'), "rod.EI_Nmm2 expects a number"),
        (("[load]", '[wall]\nmesh = "absent.stl"\n[load]'), "absent.stl"),
        (("[load]", '[wall]\nmesh = "v.stl"\nunits = "furlong"\n[load]'), "wall.units must be one of"),
        (("[load]", "[wall]\nspacing_mm = 1.0\n[load]"), "wall.mesh is missing"),
        (("[load]", "[wall]\n[load]"), "wall.mesh is missing"),
        (("normal = [1.0, 0.0, 0.0]", "normal = [0.0, 0.0, 2.0]"), "must not be parallel"),
    ],
)
def test_cli_bad_case_is_one_line_and_no_file(tmp_path, edit, fragment):
    case = tmp_path / "case.toml"
    case.write_text(CASE.replace(*edit))
    out = tmp_path / "out.csv"
    rc, _, stderr = run_cli(["rod", str(case), "-o", str(out)])
    assert rc == 2 and fragment in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert not out.exists()
