"""The discrete elastic rod (Bergou et al. 2008, "Discrete elastic rods", statics): unknowns,
parameters, reference frames and the energy, written for one rod (``vmap`` it for lanes).

Unknowns
--------
N + 1 nodes ``x_0 .. x_N`` (mm) and one material-frame angle ``theta_j`` (rad) per edge
``e_j = x_{j+1} - x_j``, interleaved as blocks ``q_j = (x_j, theta_j)``: ``q`` is (N + 1, 4) and
the last block's angle is a placeholder (there is no edge N; it is held fixed). Every energy
term is a function of at most three consecutive blocks (:func:`stencil_energy`), so the
Hessian is banded (:mod:`~jaxcath.mechanics.banded`).

The clamp (a ghost node)
------------------------
``x_0 = p - (l_0 / 2) t`` and ``x_1 = p + (l_0 / 2) t`` (``p``, ``t`` the base position and unit
tangent, ``l_0`` the first edge's rest length) and ``theta_0 = 0`` against the base normal are
fixed. The clamped edge straddles the base, so the base is the midpoint of edge 0, where its
tangent lives: node ``i`` sits at arc length ``s_i = (i - 1/2) l`` from the base (a uniform rod:
``l = L / (N - 1/2)``, the tip ``x_N`` at ``s = L``), and the bending energy, which lives on the
nodes' Voronoi intervals ``[s_i - l/2, s_i + l/2]``, covers ``[0, L - l/2]`` exactly up to the tip's
half interval (where a tip force's moment vanishes). Clamping ``x_0`` at the base instead would
move the clamp half an edge into the rod: a first-order error. ``x_0`` is a node behind the base
(inside the introducer, for a catheter).

Energy (N mm)
-------------
* stretching, per edge: ``EA / 2 (|e| / l - 1)^2 l``: ``EA`` is large (by default
  ``1e3 EI / l^2``, :func:`uniform_rod`), so the rod is nearly inextensible: under a tension P
  the strain is ``P / EA``;
* bending, per interior node i: ``EI / (2 lv) |kappa - kappa_rest|^2`` with ``lv`` the Voronoi
  length ``(l_{i-1} + l_i) / 2`` and ``kappa = (kb . m2, -kb . m1)``, the curvature binormal
  ``kb = 2 e_{i-1} x e_i / (|e_{i-1}| |e_i| + e_{i-1} . e_i)`` (``|kb| = 2 tan(phi / 2)``, phi the
  turning angle) on the two edges' averaged material directors; ``kappa_1`` bends towards m1,
  ``kappa_2`` towards m2. The rest curvature ``(k_n, k_b)`` (1/mm, per node) enters integrated,
  ``kappa_rest = 2 tan(|k| lv / 2) k / |k|``: an arc of curvature k has exactly the turning angle
  ``|k| lv`` per node;
* twisting, per interior node: ``GJ / (2 lv) (m - m_rest)^2``, the twist
  ``m = theta_i - theta_{i-1} + reference twist`` (Bergou et al.'s ``GJ (m - m_rest)^2 / l_i`` with
  ``l_i = l_{i-1} + l_i = 2 lv``);
* loads (dead, at the tip): ``-F . x_N``, and for a moment M about the fixed axis
  ``m = M / |M|``: ``-|M|`` times the sum of the signed turning angles of consecutive edges
  about m (their projections on the plane orthogonal to m, ``atan2``-based). The sum is the
  tip tangent's rotation about m from the clamped tangent, so the potential is exact for a rod
  that rotates about m (planar bending in the plane orthogonal to m, the classic end-moment
  problems); for a rod bending out of that plane it is the work of a moment that follows the
  projected tangent only (no twisting moment about the tangent), not a follower or a
  semi-tangential moment.

Reference frames (time-parallel transport)
------------------------------------------
Each edge's reference director ``a1`` is the previous accepted iterate's (:class:`Frames`),
parallel-transported from that iterate's tangent to the current one; the material directors
are ``a1, a2 = t x a1`` turned by theta. The reference twist of node i is the previous one plus
the angle from ``a1_{i-1}``, transported across the node (and turned by the previous twist),
to ``a1_i``: local to each edge and node, so the stencils stay local and the Hessian banded.
Within a Newton solve the frames are fixed data of the energy; after an accepted step
:func:`update_frames` moves them to the new iterate (which leaves the energy unchanged: the
transported frame at the new point is the same function of it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .frames import material_frame, rotate_about, safe_norm, signed_angle, tan_ratio, transport, unit

__all__ = [
    "RodShape",
    "RodParams",
    "Frames",
    "Stencils",
    "uniform_rod",
    "node_arc_length",
    "straight",
    "clamp",
    "stencil_data",
    "stencil_energy",
    "energy",
    "reference_twist",
    "update_frames",
    "STRETCH_RATIO",
]

#: The default axial stiffness, as a multiple of ``EI / l^2`` (:func:`uniform_rod`): under a tip
#: load of ``alpha EI / L^2`` the strain is ``alpha l^2 / (1e3 L^2)`` (4e-6 at alpha = 10, 50 edges),
#: far below the bending model's error, while the Hessian's stretch-to-bending stiffness ratio
#: per edge stays 1e3 (float32 still factorises it).
STRETCH_RATIO = 1e3


@dataclass(frozen=True)
class RodShape:
    """The static part of a rod (hashable; part of the compiled program): its node count.

    Attributes
    ----------
    nodes : int
        N + 1 nodes (>= 3), N edges.
    """

    nodes: int

    def __post_init__(self):
        if self.nodes < 3:
            raise ValueError(f"a rod needs at least 3 nodes, got {self.nodes}")

    @property
    def edges(self) -> int:
        return self.nodes - 1

    @property
    def free(self) -> np.ndarray:
        """(N + 1, 4) bool: the unknowns the solver moves. The clamp fixes ``x_0``, ``theta_0``
        and ``x_1``; the last block's angle is a placeholder."""
        free = np.ones((self.nodes, 4), bool)
        free[0] = False
        free[1, :3] = False
        free[-1, 3] = False
        return free


class RodParams(NamedTuple):
    """The traced numbers of one rod (jax arrays; a leading lane axis on every leaf for a batch).

    Attributes
    ----------
    rest_length : (N,) mm
    EI : (N,) N mm^2, bending stiffness per edge (a node takes its two edges' mean)
    GJ : (N,) N mm^2, torsional stiffness per edge
    EA : (N,) N, axial stiffness per edge (large: nearly inextensible)
    radius : (N,) mm, the cross-section's radius (for wall contact; not read by the energy)
    rest_curvature : (N + 1, 2) 1/mm, ``(k_n, k_b)`` per node, towards the material directors
        m1 (the base normal at the clamp) and m2 (tangent x normal); the end nodes' are unused
    rest_twist : (N + 1,) rad, the integrated rest twist per node (end nodes unused)
    base_position : (3,) mm
    base_tangent : (3,) unit
    base_normal : (3,) unit, orthogonal to the tangent (the clamped edge's m1)
    tip_force : (3,) N, dead load at ``x_N``
    tip_moment : (3,) N mm, dead moment about the fixed axis ``tip_moment / |tip_moment|``
    """

    rest_length: Any
    EI: Any
    GJ: Any
    EA: Any
    radius: Any
    rest_curvature: Any
    rest_twist: Any
    base_position: Any
    base_tangent: Any
    base_normal: Any
    tip_force: Any
    tip_moment: Any


class Frames(NamedTuple):
    """The reference frames of an iterate (the solver's carry; :func:`update_frames`).

    tangent : (N, 3) unit edge tangents; ref1 : (N, 3) unit reference directors, orthogonal to
    them; twist : (N + 1,) rad, the reference twist per node (0 at the end nodes).
    """

    tangent: Any
    ref1: Any
    twist: Any


class Stencils(NamedTuple):
    """Per interior node i = 1 .. N - 1 (leading axis N - 1): what :func:`stencil_energy` reads
    besides the blocks ``q_{i-1}, q_i, q_{i+1}``. ``a`` is edge i - 1, ``b`` edge i."""

    length: Any  # (2,) rest lengths of edges a, b, mm
    EI: Any  # () the node's bending stiffness, N mm^2
    GJ: Any  # () the node's torsional stiffness, N mm^2
    EA: Any  # (2,) axial stiffness of edges a, b, N
    stretch: Any  # (2,) weights of edges a, b's stretching (each edge counted once)
    kappa_rest: Any  # (2,) integrated rest curvature
    twist_rest: Any  # () rad
    moment: Any  # (3,) the tip moment (times the load fraction), N mm
    tangent: Any  # (2, 3) the previous iterate's tangents of edges a, b
    ref1: Any  # (2, 3) the previous iterate's reference directors
    twist: Any  # () the previous iterate's reference twist


def uniform_rod(
    nodes: int,
    length_mm: float,
    EI: float,
    GJ: float | None = None,
    radius_mm: float = 0.5,
    rest_curvature=(0.0, 0.0),
    base_position=(0.0, 0.0, 0.0),
    base_tangent=(1.0, 0.0, 0.0),
    base_normal=(0.0, 1.0, 0.0),
    tip_force=(0.0, 0.0, 0.0),
    tip_moment=(0.0, 0.0, 0.0),
    stretch_ratio: float = STRETCH_RATIO,
    dtype=jnp.float64,
) -> tuple[RodShape, RodParams]:
    """A uniform rod of total length ``length_mm`` from the base to the tip, ``nodes`` nodes.

    The edge length is ``L / (N - 1/2)`` (the clamped edge straddles the base; module
    docstring). ``GJ`` defaults to ``EI / (1 + nu)`` with ``nu = 0.3`` (an isotropic circular
    section: ``GJ = G 2I``, ``G = E / (2 (1 + nu))``), ``EA`` is ``stretch_ratio EI / l^2``. The
    base normal is made orthogonal to the tangent (Gram-Schmidt). Host-side (numpy) set-up;
    the returned params are jax arrays of ``dtype``.
    """
    shape = RodShape(int(nodes))
    n = shape.edges
    h = float(length_mm) / (n - 0.5)
    t = np.asarray(base_tangent, float)
    t = t / np.linalg.norm(t)
    nrm = np.asarray(base_normal, float)
    nrm = nrm - (nrm @ t) * t
    nrm = nrm / np.linalg.norm(nrm)
    gj = EI / 1.3 if GJ is None else GJ
    full = lambda v, k: np.full(k, float(v))
    arr = lambda a: jnp.asarray(np.asarray(a, float), dtype)
    params = RodParams(
        rest_length=arr(full(h, n)),
        EI=arr(full(EI, n)),
        GJ=arr(full(gj, n)),
        EA=arr(full(stretch_ratio * EI / h**2, n)),
        radius=arr(full(radius_mm, n)),
        rest_curvature=arr(np.tile(np.asarray(rest_curvature, float), (n + 1, 1))),
        rest_twist=arr(np.zeros(n + 1)),
        base_position=arr(base_position),
        base_tangent=arr(t),
        base_normal=arr(nrm),
        tip_force=arr(tip_force),
        tip_moment=arr(tip_moment),
    )
    return shape, params


def node_arc_length(rest_length: jax.Array) -> jax.Array:
    """(N + 1,) mm: each node's rest arc length from the base (``-l_0 / 2`` for the ghost node
    ``x_0``, ``+l_0 / 2`` for ``x_1``)."""
    s = jnp.concatenate([jnp.zeros((1,), rest_length.dtype), jnp.cumsum(rest_length)])
    return s - 0.5 * rest_length[0]


def straight(shape: RodShape, params: RodParams) -> tuple[jax.Array, Frames]:
    """The straight, untwisted rod along the base tangent: ``q`` (N + 1, 4) and its frames (every
    reference director the base normal, no twist)."""
    s = node_arc_length(params.rest_length)
    x = params.base_position[None] + s[:, None] * params.base_tangent[None]
    q = jnp.concatenate([x, jnp.zeros((shape.nodes, 1), x.dtype)], axis=1)
    n = shape.edges
    frames = Frames(
        tangent=jnp.broadcast_to(params.base_tangent, (n, 3)),
        ref1=jnp.broadcast_to(params.base_normal, (n, 3)),
        twist=jnp.zeros((shape.nodes,), x.dtype),
    )
    return q, frames


def clamp(q: jax.Array, params: RodParams) -> jax.Array:
    """``q`` with the clamped unknowns (``x_0``, ``x_1``, ``theta_0``) set from the base pose."""
    half = 0.5 * params.rest_length[0] * params.base_tangent
    q = q.at[0, :3].set(params.base_position - half).at[1, :3].set(params.base_position + half)
    return q.at[0, 3].set(jnp.zeros((), q.dtype))


def _integrated_rest(k: jax.Array, lv: jax.Array) -> jax.Array:
    """``2 tan(|k| lv / 2) k / |k|`` (2,): the rest curvature binormal's material components."""
    return lv * tan_ratio(0.5 * lv * safe_norm(k)) * k


def stencil_data(params: RodParams, frames: Frames, fraction=1.0) -> Stencils:
    """The per-node data of the N - 1 stencils, with the loads and the rest curvature times
    ``fraction`` (the load step of a continuation)."""
    n = params.rest_length.shape[0]
    a, b = np.arange(n - 1), np.arange(1, n)  # edges i - 1 and i of node i = 1 .. N - 1
    node = b
    la, lb = params.rest_length[a], params.rest_length[b]
    lv = 0.5 * (la + lb)
    last = np.zeros((n - 1, 2))
    last[:, 0] = 1.0
    last[-1, 1] = 1.0  # the last stencil also stretches edge N - 1
    dt = params.rest_length.dtype
    kap = jax.vmap(_integrated_rest)(fraction * params.rest_curvature[node], lv)
    return Stencils(
        length=jnp.stack([la, lb], axis=1),
        EI=0.5 * (params.EI[a] + params.EI[b]),
        GJ=0.5 * (params.GJ[a] + params.GJ[b]),
        EA=jnp.stack([params.EA[a], params.EA[b]], axis=1),
        stretch=jnp.asarray(last, dt),
        kappa_rest=kap,
        twist_rest=params.rest_twist[node],
        moment=jnp.broadcast_to(fraction * params.tip_moment, (n - 1, 3)),
        tangent=jnp.stack([frames.tangent[a], frames.tangent[b]], axis=1),
        ref1=jnp.stack([frames.ref1[a], frames.ref1[b]], axis=1),
        twist=frames.twist[node],
    )


def reference_twist(a1a, ta, a1b, tb, twist_old) -> jax.Array:
    """The reference twist of a node (rad): the previous ``twist_old`` plus the angle about
    ``tb`` from ``a1a`` (transported across the node, turned by ``twist_old``) to ``a1b``. The
    remaining angle is small between iterates, so the twist is never wrapped."""
    u = rotate_about(transport(a1a, ta, tb), tb, twist_old)
    return twist_old + signed_angle(u, a1b, tb)


def _edge(x0, x1, t_old, a1_old):
    """An edge's vector, length, unit tangent and transported reference director."""
    e = x1 - x0
    t = unit(e)
    return e, safe_norm(e), t, transport(a1_old, t_old, t)


def stencil_energy(z: jax.Array, d: Stencils) -> jax.Array:
    """The energy (N mm) of interior node i: its bending, its twist, its edges' stretching (as
    weighted) and its turning angle's part of the tip moment's potential.

    Parameters
    ----------
    z : (3, 4) float
        The blocks ``q_{i-1}, q_i, q_{i+1}`` (positions mm, angles rad; ``z[2, 3]`` is unused).
    d : Stencils
        One node's data (no leading axis).
    """
    ea, na, ta, a1a = _edge(z[0, :3], z[1, :3], d.tangent[0], d.ref1[0])
    eb, nb, tb, a1b = _edge(z[1, :3], z[2, :3], d.tangent[1], d.ref1[1])
    m1a, m2a = material_frame(a1a, ta, z[0, 3])
    m1b, m2b = material_frame(a1b, tb, z[1, 3])
    den = na * nb + jnp.dot(ea, eb)
    kb = 2.0 * jnp.cross(ea, eb) / jnp.where(den > 0, den, 1.0)  # folded back: guarded, rejected by its energy
    kappa = jnp.stack([0.5 * jnp.dot(kb, m2a + m2b), -0.5 * jnp.dot(kb, m1a + m1b)])
    lv = 0.5 * (d.length[0] + d.length[1])
    bend = d.EI / (2.0 * lv) * jnp.sum((kappa - d.kappa_rest) ** 2)
    m = z[1, 3] - z[0, 3] + reference_twist(a1a, ta, a1b, tb, d.twist)
    twist = d.GJ / (2.0 * lv) * (m - d.twist_rest) ** 2
    strain = jnp.stack([na, nb]) / d.length - 1.0
    stretch = jnp.sum(d.stretch * 0.5 * d.EA * strain**2 * d.length)
    mag = safe_norm(d.moment)
    axis = unit(d.moment)
    pa, pb = ea - jnp.dot(ea, axis) * axis, eb - jnp.dot(eb, axis) * axis
    work = mag * signed_angle(pa, pb, axis)
    return bend + twist + stretch - work


def _stencil_index(n_edges: int) -> np.ndarray:
    """(N - 1, 3) int: the blocks of each interior node's stencil."""
    i = np.arange(1, n_edges)
    return np.stack([i - 1, i, i + 1], axis=1)


def energy(q: jax.Array, params: RodParams, frames: Frames, fraction=1.0, node_energy=None, node_data=None):
    """The rod's total energy (N mm) at ``q`` (N + 1, 4), with the reference frames ``frames``
    of the previous iterate, the loads times ``fraction``, and the optional per-node term
    ``node_energy(x_i (3,), (per_node_i, shared)) -> ()`` summed over the nodes (``node_data =
    (per_node, shared)``: ``per_node``'s leaves have a leading N + 1 axis, ``shared`` is passed
    to every node whole; the wall contact of :mod:`~jaxcath.mechanics.contact`)."""
    d = stencil_data(params, frames, fraction)
    z = q[_stencil_index(params.rest_length.shape[0])]
    total = jnp.sum(jax.vmap(stencil_energy)(z, d)) - fraction * jnp.dot(params.tip_force, q[-1, :3])
    if node_energy is not None:
        total = total + jnp.sum(jax.vmap(node_energy, in_axes=(0, (0, None)))(q[:, :3], node_data))
    return total


def update_frames(q: jax.Array, frames: Frames) -> Frames:
    """The reference frames at ``q``: every director transported from ``frames``' tangents to
    ``q``'s (made orthonormal again against rounding), and each interior node's reference twist."""
    x = q[:, :3]
    t = jax.vmap(unit)(x[1:] - x[:-1])
    a1 = jax.vmap(transport)(frames.ref1, frames.tangent, t)
    a1 = jax.vmap(unit)(a1 - jnp.sum(a1 * t, axis=1, keepdims=True) * t)
    inner = jax.vmap(reference_twist)(a1[:-1], t[:-1], a1[1:], t[1:], frames.twist[1:-1])
    zero = jnp.zeros((1,), q.dtype)
    return Frames(tangent=t, ref1=a1, twist=jnp.concatenate([zero, inner, zero]))
