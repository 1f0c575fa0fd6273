"""The rod's static equilibrium: Newton's method on the total energy, per lane, with exact
banded Hessians, Levenberg damping, a backtracking line search and load continuation.

One rod is written for one instance (:func:`solve`); :func:`solve_rods` is the jitted
``vmap`` over a leading lane axis. Like the geometric fit (:mod:`jaxcath.fit.loop`), a lane
returns a result and a status, never an exception, and a lane's failure (a NaN load, an
unstable pose) leaves the other lanes' answers as they are.

Each iteration:

1. the gradient (``jax.grad`` of :func:`~jaxcath.mechanics.rod.energy`) and the exact Hessian,
   assembled per stencil (``jax.hessian`` of :func:`~jaxcath.mechanics.rod.stencil_energy`,
   ``vmap``-ped over the stencils, scattered into the banded blocks;
   :mod:`~jaxcath.mechanics.banded`), the clamped unknowns held fixed;
2. converged when the scaled gradient is below ``gtol`` (forces relative to
   ``F_s = max EI / L^2 + |F| + |M| / L``, moments to ``F_s l``);
3. the step ``d = -(H + mu S)^{-1} g`` from the block ``L D L^T`` factorisation (``S`` one
   edge's bending and twisting stiffness per unknown, ``EI / l^3`` and ``GJ / l``; ``mu``
   usually 0). An indefinite H still gives Newton's step; it is used where it descends
   (``g . d < 0``: near a symmetric saddle, whose unstable modes the gradient does not touch, it
   converges quadratically instead of crawling under damping). Where the step is not usable
   ``mu`` is raised tenfold and H refactorised, in the same iteration (the gradient and Hessian
   are not re-evaluated), until ``H + mu S`` is positive definite;
4. a backtracking line search along the retraction ``retract(q, a d)`` (:func:`retract`: the
   edges' lengths change by the step's first-order amount only, so a rotation does not
   stretch them), ``a`` halved up to ``line_search`` times, Armijo's sufficient decrease, all
   step lengths evaluated at once; no acceptable step raises ``mu``, a full step lowers it (to
   0: pure Newton near the solution);
5. an accepted step moves the reference frames (:func:`~jaxcath.mechanics.rod.update_frames`);
   a full undamped step below ``xtol`` (relative to the edge length, and in rad) also ends the
   solve as converged: the stretching force is known to ``EA eps`` only (``|e| / l - 1`` is
   rounded to eps), in float32 4% of the load of a 51-node cantilever at ``P L^2 / EI = 1``, so
   there the gradient test cannot pass and the step test ends the solve.

Load continuation: ``fractions`` (K,) scale the loads and the rest curvature; each load step
starts from the previous one's solution (a ``lax.scan``), so a large load is reached along a
path of equilibria: where equilibria depend on the path (past a bifurcation, with wall contact)
the path picks the one a loading process reaches, and each step starts near its answer (with
the retraction a straight start converges even at ``P L^2 / EI = 10``, in 6 iterations, but not
every load is that kind).

Status (:class:`RodStatus`, per lane, of the last load step): converged; iteration limit;
unstable (converged, but the undamped Hessian is not positive definite: a saddle, not a
stable equilibrium; e.g. a straight column above its buckling load); non-finite (a NaN or infinite
input or energy).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import banded
from .frames import safe_norm, unit
from .rod import Frames, RodParams, RodShape, clamp, energy, stencil_data, stencil_energy, straight, update_frames

__all__ = [
    "RodStatus",
    "ROD_STATUS_NAMES",
    "NewtonOptions",
    "RodSolution",
    "gradient",
    "hessian",
    "solve",
    "solve_rods",
    "load_steps",
    "retract",
]


class RodStatus(IntEnum):
    """Outcome of one rod's solve (stored as int32)."""

    CONVERGED = 0
    ITERATION_LIMIT = 1
    UNSTABLE = 2
    NON_FINITE = 3

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", " ").replace("non finite", "non-finite")


#: Status code -> name ("iteration limit").
ROD_STATUS_NAMES = {int(s): s.label for s in RodStatus}


@dataclass(frozen=True)
class NewtonOptions:
    """Static solver settings (hashable; part of the compiled program).

    Attributes
    ----------
    max_iterations : int
        Newton iterations per load step (each solves one linear system).
    gtol, xtol : float or None
        Convergence on the scaled gradient, and on a full undamped step (relative to the mean
        edge length; rad); None: 1e-9 and 1e-10 in float64, 1e-4 and 1e-4 in float32.
    line_search : int
        Step lengths tried per iteration: 1, 1/2, ... 1/2^(line_search - 1).
    armijo : float
        Sufficient decrease ``E(a d) <= E + armijo a g.d``.
    mu_min, mu_max : float
        The Levenberg damping's floor when raised from 0, and its cap (relative to one edge's
        bending and twisting stiffness).
    """

    max_iterations: int = 60
    gtol: float | None = None
    xtol: float | None = None
    line_search: int = 12
    armijo: float = 1e-4
    mu_min: float = 1e-9
    mu_max: float = 1e12

    def tolerances(self, dtype) -> tuple[float, float]:
        """``(gtol, xtol)`` for ``dtype``."""
        single = jnp.dtype(dtype) == jnp.float32
        gtol = self.gtol if self.gtol is not None else (1e-4 if single else 1e-9)
        xtol = self.xtol if self.xtol is not None else (1e-4 if single else 1e-10)
        return gtol, xtol


class RodSolution(NamedTuple):
    """One rod's equilibrium (a leading lane axis on every leaf from :func:`solve_rods`).

    q : (N + 1, 4) blocks ``(x_j mm, theta_j rad)``; x : (N + 1, 3) mm, the node positions;
    energy : () N mm; grad_norm : () N, the largest free gradient component (moments divided by
    the mean edge length); iterations : () int32, Newton iterations over all load steps;
    status : () int32, :class:`RodStatus`; frames : the reference frames at q (a warm start
    continues from ``q`` and ``frames``).
    """

    q: Any
    x: Any
    energy: Any
    grad_norm: Any
    iterations: Any
    status: Any
    frames: Any


class _State(NamedTuple):
    """One load step's Newton carry: the iterate, its frames, the damping, the iteration count,
    whether it has ended (``done``), whether the last step was a full undamped one below ``xtol``
    (``small``: the next iteration is the last), and, from the last iteration's evaluation, the
    energy, the gradient's largest component and whether the undamped factorisation succeeded."""

    q: Any
    frames: Any
    mu: Any
    it: Any
    done: Any
    small: Any
    energy: Any
    grad_norm: Any
    stable: Any


def _index(n_edges: int) -> np.ndarray:
    i = np.arange(1, n_edges)
    return np.stack([i - 1, i, i + 1], axis=1)


def gradient(q, params: RodParams, frames: Frames, fraction=1.0, node_energy=None, node_data=None):
    """``(E, dE/dq)``: the energy (N mm) and its gradient (N + 1, 4) (N per mm, N mm per rad)."""
    return jax.value_and_grad(energy)(q, params, frames, fraction, node_energy, node_data)


def hessian(q, params: RodParams, frames: Frames, fraction=1.0, node_energy=None, node_data=None) -> banded.Banded:
    """The exact Hessian of :func:`~jaxcath.mechanics.rod.energy` in the banded form, from each
    stencil's ``jax.hessian`` (and each node's, for ``node_energy``); no dense matrix."""
    n = params.rest_length.shape[0]
    index = _index(n)
    d = stencil_data(params, frames, fraction)
    h = jax.vmap(jax.hessian(stencil_energy))(q[index], d)  # (N - 1, 3, 4, 3, 4)
    node_h = None
    if node_energy is not None:
        node_h = jax.vmap(jax.hessian(node_energy), in_axes=(0, (0, None)))(q[:, :3], node_data)
    return banded.assemble(h, index, n + 1, node_h)


def retract(q: jax.Array, d: jax.Array) -> jax.Array:
    """The point a step ``d`` (N + 1, 4) leads to from ``q``: each edge takes the step's first-order
    length change ``t . (d_{j+1} - d_j)`` exactly and its direction ``e + de`` (normalised), the
    nodes are re-chained from the clamped ``x_0``, the angles move by ``d``'s.

    ``q + d`` to first order (Newton's quadratic convergence is kept), but a lateral step no
    longer stretches the edges by ``|d|^2 / (2 l)``: with a stiff ``EA`` that second-order stretch
    dominated the energy of the plain step, so the line search cut a large rotation to a few
    percent and Newton zig-zagged between stretching and bending (tens of iterations for a
    cantilever at ``P L^2 / EI = 1`` from straight; 4 with this, 6 at ``P L^2 / EI = 10``).
    """
    x = q[:, :3]
    e = x[1:] - x[:-1]
    de = d[1:, :3] - d[:-1, :3]
    t = jax.vmap(unit)(e)
    length = safe_norm(e, axis=1) + jnp.sum(t * de, axis=1)
    e_new = length[:, None] * jax.vmap(unit)(e + de)
    x_new = jnp.concatenate([x[:1], x[:1] + jnp.cumsum(e_new, axis=0)])
    return jnp.concatenate([x_new, q[:, 3:] + d[:, 3:]], axis=1)


def _factor(H: banded.Banded) -> banded.Factor:
    D, B = banded.pair_blocks(H)
    return banded.factor(D, B)


def _newton(shape: RodShape, params, opts: NewtonOptions, q, frames, fraction, node_energy, node_data, it0):
    """One load step's Newton loop from ``(q, frames)``; returns the final :class:`_State`.

    The iteration that finds the iterate converged factorises its Hessian undamped and stops
    there, so the final energy, gradient and stability come from the loop itself (one copy of
    the Hessian in the program, not a second one after it).
    """
    dt = q.dtype
    free = shape.free
    K = shape.nodes
    fmask = jnp.asarray(free, dt)
    gtol, xtol = opts.tolerances(dt)
    eps = float(jnp.finfo(dt).eps)
    length = jnp.sum(params.rest_length)
    h_mean = length / shape.edges
    scale_f = (
        jnp.max(params.EI) / length**2
        + jnp.linalg.norm(fraction * params.tip_force)
        + jnp.linalg.norm(fraction * params.tip_moment) / length
    )
    # the gradient's rounding floor: an edge vector is a difference of positions of size
    # |p| + L, so its stretch is known to eps (|p| + L) / l only, a force of EA times that (in
    # float64, 51 nodes, 2e-8 of EI / L^2: above gtol); capped so that it never decides a solve
    # that the step test must (float32)
    reach = jnp.linalg.norm(params.base_position) + length
    noise = jnp.minimum(4 * eps * jnp.max(params.EA) * reach / h_mean, 1e-6 * scale_f)
    angle = jnp.asarray(np.array([0.0, 0.0, 0.0, 1.0]), dt)
    per_dof = 1.0 + angle * (h_mean - 1.0)  # an angle's gradient / l is a force
    alphas = jnp.asarray(0.5 ** np.arange(opts.line_search), dt)
    # Levenberg's S: the bending and twisting stiffness of one edge (N / mm for a position, N mm
    # for an angle), not diag(H): diag(H) is the stretching stiffness EA / l, 1e3 times the
    # bending one, and damping by it smothered the soft bending modes that a shift is for
    damping = (
        fmask
        * (1.0 + angle * (jnp.max(params.GJ) / h_mean - 1.0))
        * jnp.where(angle > 0, 1.0, jnp.max(params.EI) / h_mean**3)
    )
    args = (fraction, node_energy, node_data)

    def body(st: _State) -> _State:
        E, g = gradient(st.q, params, st.frames, *args)
        g = g * fmask
        gmax = jnp.max(jnp.abs(g) / per_dof)
        bad = ~jnp.isfinite(E) | ~jnp.isfinite(gmax)  # a NaN input: stop now (the status says so)
        final = (gmax <= gtol * scale_f + noise) | st.small | bad
        mu = jnp.where(final, 0.0, st.mu)  # the last iteration tests the undamped Hessian
        H = banded.fix(hessian(st.q, params, st.frames, *args), free)
        f = _factor(banded.damp(H, mu, damping))
        d = banded.unpair_vector(banded.solve_factored(f, banded.pair_vector(-g)), K) * fmask

        def usable(f, d):  # positive definite, or an indefinite Newton step that still descends
            return jnp.all(jnp.isfinite(d)) & (f.ok | (jnp.sum(g * d) < 0))

        def more_damping(c):  # raise mu until H + mu S is positive definite
            mu_up = jnp.clip(c[0] * 10, opts.mu_min, opts.mu_max)
            f_up = _factor(banded.damp(H, mu_up, damping))
            return mu_up, f_up, banded.unpair_vector(banded.solve_factored(f_up, banded.pair_vector(-g)), K) * fmask

        retry = lambda c: ~usable(c[1], c[2]) & ~final & (c[0] < opts.mu_max)
        mu, f, d = jax.lax.while_loop(retry, more_damping, (mu, f, d))
        ok = usable(f, d)
        d = jnp.where(ok, d, 0.0)
        dec = jnp.sum(g * d)
        trial = jax.vmap(lambda a: energy(retract(st.q, a * d), params, st.frames, *args))(alphas)
        slack = 16 * eps * (jnp.abs(E) + scale_f * length)
        good = jnp.isfinite(trial) & (trial <= E + opts.armijo * alphas * dec + slack)
        accept = ok & jnp.any(good) & jnp.all(jnp.isfinite(d)) & ~final
        k = jnp.argmax(good)
        q_new = retract(st.q, alphas[k] * d)
        full = accept & (k == 0)
        step = (jnp.max(jnp.abs(d[:, :3])) <= xtol * h_mean) & (jnp.max(jnp.abs(d[:, 3])) <= xtol)
        q = jnp.where(accept, q_new, st.q)
        frames = jax.tree_util.tree_map(
            lambda a, b: jnp.where(accept, a, b), update_frames(q_new, st.frames), st.frames
        )
        lowered = jnp.where(mu / 10 < opts.mu_min, 0.0, mu / 10)
        raised = jnp.clip(mu * 10, opts.mu_min, opts.mu_max)
        mu = jnp.where(full, lowered, jnp.where(accept, mu, raised))
        it = st.it + (~final).astype(jnp.int32)
        return _State(q, frames, mu, it, final, full & (st.mu == 0) & step, E, gmax, f.ok)

    limit = it0 + opts.max_iterations
    cond = lambda st: (st.it < limit) & ~st.done
    zero = jnp.zeros((), dt)
    no = jnp.zeros((), bool)
    st = _State(q, frames, zero, it0, no, no, zero, zero, no)
    return jax.lax.while_loop(cond, body, st)


def solve(
    shape: RodShape,
    params: RodParams,
    options: NewtonOptions = NewtonOptions(),
    fractions=None,
    node_energy: Callable[[jax.Array, Any], jax.Array] | None = None,
    node_data=None,
    q0=None,
    frames0: Frames | None = None,
) -> RodSolution:
    """One rod's static equilibrium (no lane axis; ``vmap`` it, or call :func:`solve_rods`).

    Parameters
    ----------
    shape : RodShape
        Static: the node count.
    params : RodParams
        Traced: lengths, stiffnesses, rest curvature, base pose, loads (float32 or float64).
    options : NewtonOptions
        Static.
    fractions : (S,) float, optional
        Load steps: the loads and the rest curvature times each fraction in turn, each solve
        warm-started from the previous (default one step, ``[1.0]``); the last should be 1.
    node_energy : callable, optional
        Static: a per-node energy ``node_energy(x_i (3,) mm, (per_node_i, shared)) -> () N mm``
        added to the rod's (its Hessian goes to the diagonal 3x3 position blocks): wall contact
        plugs in here without touching the rod energy. A module-level function (it is hashed).
    node_data : (pytree, pytree), optional
        ``(per_node, shared)``: every leaf of ``per_node`` has a leading N + 1 axis (mapped over
        the nodes); ``shared`` is the same for every node (e.g. the wall's field, passed once).
    q0 : (N + 1, 4) float, optional
        Initial blocks (default the straight rod along the base tangent); the clamped unknowns
        are reset from the base pose.
    frames0 : Frames, optional
        The reference frames of ``q0`` (with ``q0``; default: computed from the straight rod's
        frames, valid for a ``q0`` whose edges turned by less than 180 degrees from it).

    Returns
    -------
    RodSolution
    """
    dt = params.rest_length.dtype
    if params.rest_length.shape != (shape.edges,):
        raise ValueError(f"params has {params.rest_length.shape[0]} edges, the shape {shape.edges}")
    q_s, frames_s = straight(shape, params)
    if q0 is None:
        q, frames = q_s, frames_s
    else:
        q = clamp(jnp.asarray(q0, dt), params)
        frames = update_frames(q, frames_s) if frames0 is None else frames0
    fractions = jnp.ones((1,), dt) if fractions is None else jnp.asarray(fractions, dt)

    def load_step(carry, fraction):
        q, frames, it = carry
        st = _newton(shape, params, options, q, frames, fraction, node_energy, node_data, it)
        return (st.q, st.frames, st.it), (st.done, st.stable, st.energy, st.grad_norm)

    (q, frames, it), (done, stable, E, gnorm) = jax.lax.scan(
        load_step, (q, frames, jnp.zeros((), jnp.int32)), fractions
    )
    finite = jnp.isfinite(E[-1]) & jnp.all(jnp.isfinite(q)) & jnp.isfinite(gnorm[-1])
    code = jnp.where(stable[-1], int(RodStatus.CONVERGED), int(RodStatus.UNSTABLE))
    code = jnp.where(done[-1], code, int(RodStatus.ITERATION_LIMIT))
    status = jnp.where(finite, code, int(RodStatus.NON_FINITE)).astype(jnp.int32)
    return RodSolution(q, q[:, :3], E[-1], gnorm[-1], it, status, frames)


@partial(jax.jit, static_argnames=("shape", "options", "node_energy"))
def solve_rods(
    shape: RodShape,
    params: RodParams,
    options: NewtonOptions = NewtonOptions(),
    fractions=None,
    node_energy=None,
    node_data=None,
) -> RodSolution:
    """:func:`solve` for a batch of rods (lanes): every leaf of ``params`` (and ``node_data``)
    has a leading lane axis B; ``fractions`` (S,) is shared. Compiled once per (shape,
    options, node_energy, dtype, B, S): other numbers do not recompile."""
    one = lambda p, nd: solve(shape, p, options, fractions, node_energy, nd)
    return jax.vmap(one)(params, node_data)


def load_steps(params: RodParams, per_step: float = 1.0, most: int = 40) -> np.ndarray:
    """Load fractions for :func:`solve` (host side): equal steps, enough that each adds at most
    ``per_step`` of the dimensionless load ``|F| L^2 / EI + |M| L / EI + |k| L`` (numpy
    params of one rod)."""
    L = float(np.sum(np.asarray(params.rest_length)))
    EI = float(np.min(np.asarray(params.EI)))
    size = (
        np.linalg.norm(np.asarray(params.tip_force)) * L**2 / EI
        + np.linalg.norm(np.asarray(params.tip_moment)) * L / EI
        + float(np.max(np.linalg.norm(np.asarray(params.rest_curvature), axis=-1))) * L
    )
    n = int(np.clip(np.ceil(size / per_step), 1, most)) if np.isfinite(size) else 1
    return np.arange(1, n + 1) / n
