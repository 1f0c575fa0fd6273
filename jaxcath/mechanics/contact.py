"""Wall contact for the rod: the vessel's signed distance and an augmented Lagrangian.

The wall is the cubic B-spline of the vessel's narrow-band signed distance
(:mod:`jaxcath.fields.spline`, C2, negative inside). Node i of the rod, of cross-section
radius r_i, must keep its centre r_i inside the wall: ``c_i(x) = sdf(x_i) + r_i <= 0``.

**The contact law** is the augmented Lagrangian of those constraints (Nocedal & Wright,
section 17.4; the form for inequalities of Rockafellar 1973): with multipliers lambda_i >= 0 (N)
and a penalty rho (N/mm), each Newton solve minimises the rod's energy plus

    sum_i  ( max(0, lambda_i + rho c_i)^2 - lambda_i^2 ) / (2 rho)        (N mm)

and the multipliers are then updated, ``lambda_i <- max(0, lambda_i + rho c_i)``, until the
largest violation is below ``tol_mm`` and the multipliers have settled. At that fixed point
``lambda_i`` is node i's wall force (its magnitude, N; it acts along ``-grad sdf``, into the
lumen) and ``c_i <= tol``: the force does not depend on rho, which only sets how many updates
it takes (a plain penalty's forces grow with its stiffness: 5.9, 13.3 and 40.9 N at 1e2, 1e3,
1e4 in issue 25's prototype). Frictionless: the force is normal to the wall.

**rho** is a multiple ``penalty`` of the rod's bending stiffness at its edge scale, ``EI / l^3``
(the force that bends one edge by 1 mm): stiff enough that a few updates settle the force, soft
enough that the Newton steps stay well conditioned in float32.

**Insertion.** A catheter is pushed in: :func:`insert` grows the rod from a short stub at the
access point to its full length through the given fractions of its length (fixed node count, so
shapes are static; the edges lengthen), each equilibrium warm-started from the previous one
pushed along its own path (:func:`advance`), as a ``lax.scan``. Equilibria in a curved vessel depend on that
path: a straight rod placed at full length across a bend starts outside the wall.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..fields.sdf import SdfGrid, build_sdf
from ..fields.spline import SplineField, sample_spline, spline_field
from .frames import safe_norm
from .newton import NewtonOptions, RodSolution, RodStatus, solve
from .rod import RodParams, RodShape, clamp, straight, update_frames

__all__ = [
    "Wall",
    "ContactOptions",
    "ContactData",
    "WallSolution",
    "wall_from_field",
    "wall_from_grid",
    "wall_from_mesh",
    "wall_distance",
    "contact_energy",
    "solve_in_wall",
    "insert",
    "advance",
]


class Wall(NamedTuple):
    """The wall as traced data (jax arrays): :class:`~jaxcath.fields.spline.SplineField`'s fields.

    coefficients : (nx, ny, nz); origin, lo, hi : (3,) mm; spacing : () mm.
    """

    coefficients: Any
    origin: Any
    spacing: Any
    lo: Any
    hi: Any


def wall_from_field(field: SplineField, dtype=jnp.float32) -> Wall:
    """A :class:`Wall` on the device from a host :class:`~jaxcath.fields.spline.SplineField`."""
    return Wall(
        coefficients=jnp.asarray(field.coefficients, dtype),
        origin=jnp.asarray(field.origin, dtype),
        spacing=jnp.asarray(field.spacing, dtype),
        lo=jnp.asarray(field.lo, dtype),
        hi=jnp.asarray(field.hi, dtype),
    )


def wall_from_grid(grid: SdfGrid, dtype=jnp.float32) -> Wall:
    """A :class:`Wall` from a signed-distance grid (host prefilter, then to the device)."""
    np_dtype = np.float64 if jnp.dtype(dtype) == jnp.float64 else np.float32
    return wall_from_field(spline_field(grid, np_dtype), dtype)


def wall_from_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    end_faces: np.ndarray | None = None,
    spacing_mm: float = 1.0,
    band_mm: float = 6.0,
    dtype=jnp.float32,
) -> Wall:
    """A :class:`Wall` from a closed vessel surface (host: :func:`~jaxcath.fields.sdf.build_sdf`).

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Closed (watertight).
    end_faces : (k,) int, optional
        Faces that close the vessel's ends: caps are not walls, the field is negative past them.
    spacing_mm, band_mm : float, mm
        The grid's voxel size and the half-width of its band of exact distances.
    """
    grid = build_sdf(vertices, faces, spacing_mm=spacing_mm, band_mm=band_mm, end_faces=end_faces)
    return wall_from_grid(grid, dtype)


def wall_distance(wall: Wall, point) -> jax.Array:
    """The wall's signed distance at one point (mm; negative inside), C2 in the point."""
    return sample_spline(wall.coefficients, wall.origin, wall.spacing, wall.lo, wall.hi, point)


class ContactData(NamedTuple):
    """Per-node data of the contact law (a leading N + 1 axis on every leaf).

    multiplier : (N + 1,) N, lambda_i >= 0; penalty : (N + 1,) N/mm, rho; radius : (N + 1,) mm,
    the cross-section radius at the node; active : (N + 1,) bool, the nodes the wall acts on
    (not the two clamped ones, x_0 behind the base and x_1 ahead of it).
    """

    multiplier: Any
    penalty: Any
    radius: Any
    active: Any


def contact_energy(x, node_data: tuple[ContactData, Wall]) -> jax.Array:
    """One node's augmented-Lagrangian wall term (N mm): ``(max(0, lambda + rho c)^2 - lambda^2) / (2 rho)``.

    The solver's per-node energy (:func:`~jaxcath.mechanics.newton.solve`'s ``node_energy``).

    Parameters
    ----------
    x : (3,) mm
    node_data : (ContactData, Wall)
        One node's fields (no leading axis), and the wall (shared by all nodes).
    """
    data, wall = node_data
    c = wall_distance(wall, x) + data.radius
    t = jnp.maximum(data.multiplier + data.penalty * c, 0.0)
    e = (t * t - data.multiplier * data.multiplier) / (2.0 * data.penalty)
    return jnp.where(data.active, e, 0.0)


@dataclass(frozen=True)
class ContactOptions:
    """Static settings of the contact law (hashable; part of the compiled program).

    Attributes
    ----------
    penalty : float
        rho as a multiple of ``EI / l^3`` (the rod's bending stiffness at its edge length).
    tol_mm : float
        Largest allowed penetration of a node's surface into the wall, mm.
    force_rtol : float
        The multipliers have settled when none changed by more than this fraction of the
        largest (or of the rod's force scale ``EI / L^2``, if larger).
    updates : int
        Most multiplier updates per equilibrium.
    """

    penalty: float = 1.0
    tol_mm: float = 1e-3
    force_rtol: float = 1e-3
    updates: int = 40


class WallSolution(NamedTuple):
    """One rod's equilibrium inside the wall.

    rod : RodSolution
        The last Newton solve (its status: that solve's).
    force : (N + 1,) N
        Each node's wall force, along ``-grad sdf``: ``max(0, lambda + rho c)`` at the returned
        equilibrium (the settled multiplier, to within rho times the remaining gap).
    gap : (N + 1,) mm
        ``-(sdf + radius)``: the clearance between the node's surface and the wall (>= -tol_mm).
    updates : () int32
        Multiplier updates taken.
    iterations : () int32
        Newton iterations over all the solves (the cost).
    status : () int32
        :class:`~jaxcath.mechanics.newton.RodStatus`: the rod's, or ITERATION_LIMIT when the
        multipliers did not settle within ``updates``.
    """

    rod: RodSolution
    force: Any
    gap: Any
    updates: Any
    iterations: Any
    status: Any


def _penalty(params: RodParams, rho_factor: float):
    l = jnp.mean(params.rest_length)
    return rho_factor * jnp.min(params.EI) / l**3


def _node_radius(params: RodParams) -> jax.Array:
    """Per-node radius: node j takes its edges' largest (the tip its last edge's)."""
    r = params.radius
    return jnp.concatenate([r[:1], jnp.maximum(r[:-1], r[1:]), r[-1:]])


def solve_in_wall(
    shape: RodShape,
    params: RodParams,
    wall: Wall,
    options: NewtonOptions = NewtonOptions(),
    contact: ContactOptions = ContactOptions(),
    q0=None,
    frames0=None,
    multiplier0=None,
) -> WallSolution:
    """One rod's static equilibrium inside the wall (no lane axis; ``vmap`` it for lanes).

    Newton solves (:func:`~jaxcath.mechanics.newton.solve`) with the contact term, between
    multiplier updates, each warm-started from the last (``lax.while_loop``).

    Parameters
    ----------
    shape, params, options
        As for :func:`~jaxcath.mechanics.newton.solve`.
    wall : Wall
    contact : ContactOptions
        Static.
    q0, frames0 : optional
        A warm start (a previous equilibrium's ``q`` and ``frames``).
    multiplier0 : (N + 1,) N, optional
        A warm start of the wall forces.

    Returns
    -------
    WallSolution
    """
    dt = params.rest_length.dtype
    K = shape.nodes
    rho = _penalty(params, contact.penalty)
    active = jnp.asarray(np.arange(K) >= 2)  # nodes 0 and 1 are the clamp
    radius = _node_radius(params)
    lam0 = jnp.zeros((K,), dt) if multiplier0 is None else jnp.asarray(multiplier0, dt)
    if q0 is None:
        q0, frames0 = straight(shape, params)
    elif frames0 is None:  # q0's frames, transported from the straight rod's (as newton.solve does)
        q0 = clamp(jnp.asarray(q0, dt), params)
        frames0 = update_frames(q0, straight(shape, params)[1])
    L = jnp.sum(params.rest_length)
    f_scale = jnp.min(params.EI) / L**2

    def data(lam):
        return ContactData(lam, jnp.full((K,), rho, dt), radius, active)

    def violation(x):
        c = jax.vmap(lambda p: wall_distance(wall, p))(x) + radius
        return jnp.where(active, c, -jnp.inf)

    def one(carry):
        q, frames, lam, k, _, _, its = carry
        sol = solve(shape, params, options, None, contact_energy, (data(lam), wall), q, frames)
        c = violation(sol.x)
        lam_new = jnp.where(active, jnp.maximum(lam + rho * c, 0.0), 0.0)
        change = jnp.max(jnp.abs(lam_new - lam))
        settled = (jnp.max(c) <= contact.tol_mm) & (
            change <= contact.force_rtol * jnp.maximum(jnp.max(lam_new), f_scale)
        )
        return sol.q, sol.frames, lam_new, k + 1, settled, sol.status, its + sol.iterations

    def cond(carry):
        *_, k, settled, status, _ = carry
        return (k < contact.updates) & ~settled & (status != int(RodStatus.NON_FINITE))

    zero = jnp.zeros((), jnp.int32)
    start = (jnp.asarray(q0, dt), frames0, lam0, zero, jnp.zeros((), bool), zero, zero)
    q, frames, lam, k, settled, _, its = jax.lax.while_loop(cond, one, start)
    # the reported equilibrium: one more solve at the settled multipliers (its status and shape)
    sol = solve(shape, params, options, None, contact_energy, (data(lam), wall), q, frames)
    c = violation(sol.x)
    gap = -c
    # the force that balances the returned equilibrium: the contact term's gradient there (equal
    # to the settled multipliers to within rho times the remaining gap)
    force = jnp.where(active, jnp.maximum(lam + rho * c, 0.0), 0.0)
    status = jnp.where(
        (sol.status == int(RodStatus.CONVERGED)) & ~settled, int(RodStatus.ITERATION_LIMIT), sol.status
    ).astype(jnp.int32)
    return WallSolution(sol, force, jnp.where(active, gap, jnp.inf), k, its + sol.iterations, status)


def advance(q, multiplier, rest_old, rest_new, base_position, base_tangent):
    """Follow-the-leader warm start: the rod pushed in by ``sum(rest_new) - sum(rest_old)``.

    A catheter pushed through a vessel follows its own path: the new rod lies along the old
    one's centre line (node i at the same arc length from the base as before), and the length
    it gained goes on past the old tip along the tip's tangent. Wall forces stay where they
    were along the path (the wall has not moved); past the old tip they start at 0. Angles
    are kept.

    Parameters
    ----------
    q : (N + 1, 4) the old equilibrium's blocks; multiplier : (N + 1,) N, its wall forces
    rest_old, rest_new : (N,) mm, the old and new rest lengths
    base_position, base_tangent : (3,) the clamp (nodes behind the base go along its tangent)

    Returns
    -------
    (q, multiplier) for the new rest lengths.
    """
    x = q[:, :3]
    dt = q.dtype
    zero = jnp.zeros((1,), dt)
    s_old = jnp.concatenate([zero, jnp.cumsum(safe_norm(x[1:] - x[:-1]))])
    s_new = jnp.concatenate([zero, jnp.cumsum(rest_new)])
    # arc length along the old rod from its x_0; the base (edge 0's midpoint) is at l_0 / 2 in both
    query = s_new - 0.5 * rest_new[0] + 0.5 * rest_old[0]
    base_s = 0.5 * rest_old[0]
    tip_t = x[-1] - x[-2]
    tip_t = tip_t / safe_norm(tip_t)
    along = jnp.stack([jnp.interp(query, s_old, x[:, k]) for k in range(3)], axis=1)
    behind = base_position[None] + (query - base_s)[:, None] * base_tangent[None]
    beyond = x[-1][None] + (query - s_old[-1])[:, None] * tip_t[None]
    xs = jnp.where((query < base_s)[:, None], behind, jnp.where((query > s_old[-1])[:, None], beyond, along))
    lam = jnp.where(query > s_old[-1], 0.0, jnp.interp(query, s_old, multiplier))
    return q.at[:, :3].set(xs), lam


def insert(
    shape: RodShape,
    params: RodParams,
    wall: Wall,
    fractions,
    options: NewtonOptions = NewtonOptions(),
    contact: ContactOptions = ContactOptions(),
) -> WallSolution:
    """Push the rod in: equilibria at growing inserted lengths, each from the previous (``lax.scan``).

    Parameters
    ----------
    shape, params, wall, options, contact
        As for :func:`solve_in_wall`; ``params.rest_length`` is the full length's.
    fractions : (S,) float
        Inserted fraction of the length at each step, increasing, the last 1 (e.g.
        ``linspace(0.1, 1, 10)``); the loads and rest curvature apply in full at every step.

    Returns
    -------
    WallSolution
        At every step: a leading S axis on every leaf.
    """
    dt = params.rest_length.dtype
    fr = jnp.asarray(fractions, dt)
    K = shape.nodes
    p0 = params._replace(rest_length=params.rest_length * fr[0])
    q, frames = straight(shape, p0)
    carry0 = (q, frames, jnp.zeros((K,), dt), fr[0])

    def step(carry, f):
        q, frames, lam, f_prev = carry
        p = params._replace(rest_length=params.rest_length * f)
        # pushed in: the longer rod along the previous one's path, the gained length past its tip
        q, lam = advance(q, lam, params.rest_length * f_prev, p.rest_length, params.base_position, params.base_tangent)
        frames = update_frames(q, frames)
        sol = solve_in_wall(shape, p, wall, options, contact, q, frames, lam)
        return (sol.rod.q, sol.rod.frames, sol.force, f), sol

    _, sols = jax.lax.scan(step, carry0, fr)
    return sols
