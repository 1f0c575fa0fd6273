"""Stage: the catheter as an elastic rod pushed through the vessel, after the geometric fit (issue 25).

The geometric fit says how each actuator bends at each position (its bending vector w); this
stage says where the catheter then rests and how hard it presses on the wall. For every
configuration, one rod (:mod:`jaxcath.mechanics.rod`), clamped at the vessel's access end on
the centre line (position and tangent there), is pushed in along the sweep's positions; each
position's equilibrium in the wall (:func:`jaxcath.mechanics.contact.solve_in_wall`) starts
from the previous one's, a ``lax.scan`` per configuration, configurations ``vmap``-ped.

**The rod** has ``shaft_edges`` edges of shaft (straight at rest, EI ``shaft_EI``; their
length grows as the catheter goes in: at position j the shaft reaches the centre line's arc
length s_j, where the geometric model puts the catheter's proximal end) and ``catheter_edges``
equal edges over the configuration's parts (proximal to distal). An edge takes the part under
its midpoint: an actuator's edges bend at rest by the fitted w of that position (the
designer steers as the fit says) with stiffness ``actuator_EI``; a rigid component's edges are
``component_EI`` stiff; radii are the parts' (the shaft's ``shaft_radius_mm``). A node's rest
curvature is the mean of its two edges'.

**Frames.** w is measured in the catheter's proximal frame, the fit's ``T(z)`` at point j. The
rod's base normal is the centre line's rotation-minimising (Bishop) normal at the access end,
so a twist-free rod along the centre line carries the Bishop frame to point j; w is turned by
the angle of the fit's ``v0`` in that frame (the catheter's roll at the handle) before it
becomes the rod's rest curvature. Under load the rod twists as the energy says.

**Insertion.** Before the first position the whole rod grows from ``1 / (pre_steps + 1)`` of
its length at the first position to that length in ``pre_steps`` steps (a straight rod at full
length would start outside a curved vessel); then one equilibrium per position. Every step
starts from the previous equilibrium pushed in along its own path
(:func:`~jaxcath.mechanics.contact.advance`).

Assumptions (docs/mechanics.md): quasi-static, frictionless contact at the nodes, isotropic
cross-sections, the fitted w imposed as rest curvature (not a pressure model of the McKibben
actuators), the proximal shaft pushed, not pulled, from the access point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..anatomy.aorta import Aorta
from ..catheter.design import KIND_INDEX, DesignBatch
from ..catheter.kinematics import quat_to_matrix
from ..fit.initial import bishop_frames
from ..mechanics.contact import (
    ContactOptions,
    Wall,
    WallSolution,
    advance,
    solve_in_wall,
    wall_from_mesh,
)
from ..mechanics.newton import NewtonOptions, RodStatus
from ..mechanics.rod import STRETCH_RATIO, RodParams, RodShape, straight, update_frames
from ..polyline import arc_length

#: The shortest shaft edge (mm): at a position close to the access end the shaft would
#: otherwise shrink to edges of micrometres, whose stretching stiffness (EA ~ EI / l^2) no
#: factorisation survives.
MIN_SHAFT_EDGE_MM = 0.5

__all__ = ["RodModel", "CatheterRods", "MechanicsResult", "catheter_rods", "position_steps", "solve_catheters"]


@dataclass(frozen=True)
class RodModel:
    """The catheter's mechanical parameters (mm, N).

    Attributes
    ----------
    shaft_EI_Nmm2 : float
        The delivery shaft's bending stiffness. Not published for TAVI delivery systems: a
        parameter (default 5,000 N mm^2, a 0.045" (1.14 mm) solid nitinol wire's at 60 GPa;
        guidewires' flexural moduli span 9.5-158 GPa, Harrison et al. 2011, J Endovasc Ther
        18:797).
    actuator_EI_Nmm2 : float
        A McKibben actuator's (depends on its pressure; default 2,000 N mm^2).
    component_EI_Nmm2 : float
        The rigid components' (sensors, valve): 100x the shaft's, stiff against the others
        while the rod's Hessian stays well conditioned.
    shaft_radius_mm : float
    shaft_edges, catheter_edges : int
        Static: the rod's resolution (part of the compiled program).
    pre_steps : int
        Static: insertion steps before the first position.
    """

    shaft_EI_Nmm2: float = 5000.0
    actuator_EI_Nmm2: float = 2000.0
    component_EI_Nmm2: float = 5e5
    shaft_radius_mm: float = 1.5
    shaft_edges: int = 24
    catheter_edges: int = 40
    pre_steps: int = 8

    @property
    def shape(self) -> RodShape:
        return RodShape(self.shaft_edges + self.catheter_edges + 1)


class CatheterRods(NamedTuple):
    """Per configuration, the rod's static layout as numbers (numpy, leading axis C).

    catheter_edge : (C,) mm, the catheter's edge length; EI, radius : (C, N) per edge (shaft
    first); actuator : (C, N) int, each edge's actuator slot (-1: none).
    """

    catheter_edge: np.ndarray
    EI: np.ndarray
    radius: np.ndarray
    actuator: np.ndarray


def catheter_rods(batch: DesignBatch, model: RodModel) -> CatheterRods:
    """The rods of a batch's configurations (host): which part is under each catheter edge."""
    C = len(batch.names)
    Ns, Nc = model.shaft_edges, model.catheter_edges
    h = batch.length / Nc
    mid = (np.arange(Nc) + 0.5)[None] * h[:, None]  # (C, Nc) mm from the catheter's proximal end
    ends = np.cumsum(np.where(batch.part_mask, batch.part_length, 0.0), axis=1)  # (C, NP)
    part = np.stack([np.searchsorted(ends[c], mid[c], side="right") for c in range(C)])
    part = np.minimum(part, batch.part_length.shape[1] - 1)
    take = lambda a: np.take_along_axis(a, part, axis=1)
    kind = take(batch.part_kind)
    act = take(batch.part_actuator)
    is_act = kind == KIND_INDEX["actuator"]
    EI_c = np.where(is_act, model.actuator_EI_Nmm2, model.component_EI_Nmm2)
    EI_c = np.where(kind == KIND_INDEX["spacer"], model.shaft_EI_Nmm2, EI_c)
    EI = np.concatenate([np.full((C, Ns), model.shaft_EI_Nmm2), EI_c], axis=1)
    radius = np.concatenate([np.full((C, Ns), model.shaft_radius_mm), take(batch.part_radius)], axis=1)
    actuator = np.concatenate([np.full((C, Ns), -1), np.where(is_act, act, -1)], axis=1)
    return CatheterRods(h, EI, radius, actuator.astype(np.int32))


class PositionSteps(NamedTuple):
    """One configuration's insertion steps (numpy; leading axis S = pre_steps + J, padded).

    rest_length : (S, N) mm; w : (S, K, 2) 1/mm, the actuators' rest bending in the rod's frame;
    problem : (S,) int, the problem each step answers (-1: an insertion or padding step).
    """

    rest_length: np.ndarray
    w: np.ndarray
    problem: np.ndarray


def _roll_angles(centerline: np.ndarray, q: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The fit's proximal v0 = T(z) e2 as an angle in the centre line's Bishop frame at j."""
    _, V, Nn = bishop_frames(centerline)
    R = np.asarray(jax.vmap(quat_to_matrix)(jnp.asarray(q, jnp.float64 if q.dtype == np.float64 else jnp.float32)))
    v0 = R[:, :, 1]
    return np.arctan2(np.sum(v0 * Nn[j], axis=1), np.sum(v0 * V[j], axis=1))


def position_steps(
    rods: CatheterRods, model: RodModel, centerline: np.ndarray, c: np.ndarray, j: np.ndarray, q, w, J: int
) -> PositionSteps:
    """Every configuration's steps: ``pre_steps`` insertion steps, then its positions in order.

    Parameters
    ----------
    rods : CatheterRods
    centerline : (M, 3) mm, access end first
    c, j : (n,) int, each problem's configuration and position
    q : (n, 4) the fits' quaternions; w : (n, K, 2) 1/mm the fits' bending vectors
    J : int, positions per configuration after padding (at least the most any has)

    Returns
    -------
    PositionSteps with a leading configuration axis: (C, S, ...).
    """
    C = len(rods.catheter_edge)
    Ns, Nc = model.shaft_edges, model.catheter_edges
    s = arc_length(centerline)
    phi = _roll_angles(centerline, np.asarray(q), np.asarray(j))
    cph, sph = np.cos(phi), np.sin(phi)
    w = np.asarray(w, np.float64)
    w_rod = np.stack(
        [cph[:, None] * w[..., 0] - sph[:, None] * w[..., 1], sph[:, None] * w[..., 0] + cph[:, None] * w[..., 1]], -1
    )
    K = w.shape[1]
    S = model.pre_steps + J
    rest = np.zeros((C, S, Ns + Nc))
    wk = np.zeros((C, S, K, 2))
    prob = np.full((C, S), -1, np.int64)
    for ci in range(C):
        idx = np.flatnonzero(c == ci)
        idx = idx[np.argsort(j[idx])]
        if len(idx) == 0:  # no positions: one step at the access, never reported
            shaft = np.full(1, 1.0)
            wsel = np.zeros((1, K, 2))
        else:
            shaft = s[j[idx]]
            wsel = w_rod[idx]
        n = min(len(shaft), J)
        full = np.concatenate(
            [
                np.full((n, Ns), 0.0) + (np.maximum(shaft[:n], MIN_SHAFT_EDGE_MM * Ns) / (Ns - 0.5))[:, None],
                np.full((n, Nc), rods.catheter_edge[ci]),
            ],
            axis=1,
        )
        pre = full[:1] * (np.arange(1, model.pre_steps + 1) / (model.pre_steps + 1))[:, None]
        steps = np.concatenate([pre, full, np.repeat(full[-1:], J - n, axis=0)])
        rest[ci] = steps
        wk[ci] = np.concatenate(
            [np.repeat(wsel[:1], model.pre_steps, axis=0), wsel[:n], np.repeat(wsel[n - 1 : n], J - n, axis=0)]
        )
        if len(idx):
            prob[ci, model.pre_steps : model.pre_steps + n] = idx[:n]
    return PositionSteps(rest, wk, prob)


class MechanicsResult(NamedTuple):
    """Per problem (the sweep's order): the wall force and the rod's equilibrium.

    force_max, force_sum : (n,) N, the largest node force and the total; status : (n,) int
    (:class:`~jaxcath.mechanics.newton.RodStatus`); x : (n, N + 1, 3) mm, the rod's nodes;
    force : (n, N + 1) N per node; updates, iterations : (n,) the multiplier updates and the
    Newton iterations over all their solves; step_iterations : (C, S) the Newton iterations of
    every configuration's steps, the insertion steps before the first position included.
    """

    force_max: np.ndarray
    force_sum: np.ndarray
    status: np.ndarray
    x: np.ndarray
    force: np.ndarray
    updates: np.ndarray
    iterations: np.ndarray
    step_iterations: np.ndarray


def _params(rl, EI, radius, k_rest, base, tangent, normal, dt) -> RodParams:
    N = rl.shape[0]
    return RodParams(
        rest_length=rl,
        EI=EI,
        GJ=EI / 1.3,
        EA=STRETCH_RATIO * EI / rl**2,
        radius=radius,
        rest_curvature=k_rest,
        rest_twist=jnp.zeros((N + 1,), dt),
        base_position=base,
        base_tangent=tangent,
        base_normal=normal,
        tip_force=jnp.zeros((3,), dt),
        tip_moment=jnp.zeros((3,), dt),
    )


def _node_curvature(w_k, actuator):
    """(N + 1, 2) rest curvature per node from each edge's actuator slot and the slots' w."""
    edge = jnp.where((actuator >= 0)[:, None], w_k[jnp.maximum(actuator, 0)], 0.0)  # (N, 2)
    z = jnp.zeros((1, 2), edge.dtype)
    return 0.5 * (jnp.concatenate([z, edge]) + jnp.concatenate([edge, z]))


def _one_catheter(shape, newton, contact, wall, base, tangent, normal, EI, radius, actuator, rest, w):
    """One configuration's insertion: a scan over its steps (no lane axis)."""
    dt = rest.dtype
    p0 = _params(rest[0], EI, radius, _node_curvature(w[0], actuator), base, tangent, normal, dt)
    q, frames = straight(shape, p0)
    K = shape.nodes

    def step(carry, xs):
        q, frames, lam, rl_prev = carry
        rl, wk = xs
        p = _params(rl, EI, radius, _node_curvature(wk, actuator), base, tangent, normal, dt)
        # pushed in along its own path, the gained length past the tip (insertion steps and
        # positions alike)
        q, lam = advance(q, lam, rl_prev, rl, base, tangent)
        frames = update_frames(q, frames)
        sol: WallSolution = solve_in_wall(shape, p, wall, newton, contact, q, frames, lam)
        out = (sol.rod.x, sol.force, sol.status, sol.updates, sol.iterations)
        return (sol.rod.q, sol.rod.frames, sol.force, rl), out

    _, outs = jax.lax.scan(step, (q, frames, jnp.zeros((K,), dt), rest[0]), (rest, w))
    return outs


def solve_catheters(
    batch: DesignBatch,
    aorta: Aorta,
    c: np.ndarray,
    j: np.ndarray,
    q: np.ndarray,
    w: np.ndarray,
    model: RodModel = RodModel(),
    newton: NewtonOptions = NewtonOptions(),
    contact: ContactOptions = ContactOptions(),
    wall: Wall | None = None,
    dtype=jnp.float32,
    chunk: int = 128,
) -> MechanicsResult:
    """The mechanics stage: every problem's equilibrium, configurations batched.

    Parameters
    ----------
    batch : DesignBatch
    aorta : Aorta
        Its centre line (access end first) and closed surface (``end_faces``: caps are not walls).
    c, j, q, w : the problems' configurations, positions and fits (the sweep's solutions).
    model, newton, contact : the parameters and the solvers' static settings.
    wall : Wall, optional
        A prebuilt wall (default: from the aorta's surface, 1 mm voxels).
    chunk : int
        Configurations per compiled call (the last chunk padded: one program).

    Returns
    -------
    MechanicsResult
    """
    shape = model.shape
    if wall is None:
        wall = wall_from_mesh(aorta.vertices, aorta.faces, getattr(aorta, "end_faces", None), dtype=dtype)
    rods = catheter_rods(batch, model)
    J = max(int(np.max(np.bincount(c, minlength=len(batch.names)))), 1)
    steps = position_steps(rods, model, aorta.centerline, c, j, q, w, J)
    cl = aorta.centerline
    T, V, _ = bishop_frames(cl)
    f = lambda a: jnp.asarray(a, dtype)
    base, tangent, normal = f(cl[0]), f(T[0]), f(V[0])
    # the wall, the clamp and the static settings are arguments, not constants baked into the
    # program (a closed-over 40 MB field made every Newton iteration several times slower)
    one = lambda wall, base, tangent, normal, EI, radius, act, rest, wk: _one_catheter(
        shape, newton, contact, wall, base, tangent, normal, EI, radius, act, rest, wk
    )
    run = jax.jit(jax.vmap(one, in_axes=(None, None, None, None, 0, 0, 0, 0, 0)))
    C = len(batch.names)
    n = len(c)
    K1 = shape.nodes
    x = np.zeros((n, K1, 3))
    force = np.zeros((n, K1))
    status = np.full(n, int(RodStatus.NON_FINITE), np.int32)
    updates = np.zeros(n, np.int32)
    its = np.zeros(n, np.int32)
    step_its = np.zeros((C, steps.rest_length.shape[1]), np.int32)
    for lo in range(0, C, chunk):
        rows = np.arange(lo, lo + chunk) % C  # the last chunk repeats rows: one program shape
        outs = run(
            wall,
            base,
            tangent,
            normal,
            f(rods.EI[rows]),
            f(rods.radius[rows]),
            jnp.asarray(rods.actuator[rows]),
            f(steps.rest_length[rows]),
            f(steps.w[rows]),
        )
        xo, fo, so, uo, io = (np.asarray(o) for o in outs)
        real = rows[: min(chunk, C - lo)]
        for k, ci in enumerate(real):
            step_its[ci] = io[k]
            pr = steps.problem[ci]
            keep = pr >= 0
            x[pr[keep]] = xo[k][keep]
            force[pr[keep]] = fo[k][keep]
            status[pr[keep]] = so[k][keep]
            updates[pr[keep]] = uo[k][keep]
            its[pr[keep]] = io[k][keep]
    return MechanicsResult(force.max(axis=1), force.sum(axis=1), status, x, force, updates, its, step_its)
