"""Positions and initial guesses (host side, vectorised numpy).

Initial guesses come from the aorta centre line's local shape: a rotation-minimising (Bishop)
frame is transported along the centre line, and the centre line's curvature vector is
expressed in it. A catheter that follows the centre line from ``q_j`` has, at each point, the
frame transported there, so an actuator spanning aorta arc lengths ``[a, b]`` should carry the
mean curvature vector over that span. Start kinds:

0. ``shape``: each actuator takes the mean curvature vector over its own span;
1. ``shape-extended``: each actuator also takes the turning of the rigid parts distal to it
   (up to the next actuator or the tip), which rigid parts cannot bend themselves;
2. ``chord``: a straight catheter along the chord from ``q_j`` to the point one catheter
   length ahead;
3. / 4. ``previous`` / ``next`` position: the solution at ``q_{j-1}`` / ``q_{j+1}`` (second pass).
"""

from __future__ import annotations

import numpy as np

from ..catheter.kinematics import matrix_to_quat
from ..polyline import arc_length

START_KINDS = ("shape", "shape-extended", "chord", "previous", "next")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) taking unit vectors a to b by the smallest angle."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    f = 1.0 / np.maximum(1.0 + c, 1e-12)
    return np.eye(3) + K + (K @ K) * f[..., None, None]


def bishop_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation-minimising frames along a polyline.

    Returns
    -------
    T, V, N : (n, 3) float
        Unit tangent (central differences), and the transported normals.
    """
    T = _unit(np.gradient(points, arc_length(points), axis=0))
    V = np.empty_like(T)
    seed = np.eye(3)[np.argmin(np.abs(T[0]))]
    V[0] = _unit(seed - (seed @ T[0]) * T[0])
    for i in range(1, len(T)):  # sequential by nature; once per aorta (~100 points)
        V[i] = _min_rotation(T[i - 1], T[i]) @ V[i - 1]
        V[i] = _unit(V[i] - (V[i] @ T[i]) * T[i])
    return T, V, np.cross(T, V)


def curvature_integral(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative turning of the tangent in the Bishop frame.

    Returns
    -------
    s : (n,) float, mm
    turn : (n, 2) float, rad
        ``turn[i] = integral_0^{s_i} (k . V, k . N) ds`` with k the curvature vector, so the mean
        bending vector over ``[a, b]`` is ``(turn(b) - turn(a)) / (b - a)``.
    """
    s = arc_length(points)
    T, V, N = bishop_frames(points)
    dT = T[1:] - T[:-1]
    ang = np.arctan2(np.linalg.norm(np.cross(T[:-1], T[1:]), axis=1), np.sum(T[:-1] * T[1:], axis=1))
    d = _unit(dT - np.sum(dT * T[:-1], axis=1, keepdims=True) * T[:-1])
    d = np.where(np.linalg.norm(dT, axis=1, keepdims=True) > 1e-12, d, 0.0)
    Vm, Nm = V[:-1], N[:-1]
    inc = ang[:, None] * np.stack([np.sum(d * Vm, axis=1), np.sum(d * Nm, axis=1)], axis=1)
    return s, np.concatenate([np.zeros((1, 2)), np.cumsum(inc, axis=0)])


def positions(centerline: np.ndarray, lengths: np.ndarray, first: int = 0) -> list[np.ndarray]:
    """Aorta positions per configuration: every ``q_j`` from point ``first`` until the tip of a
    catheter of length ``L`` (following the centre line) reaches its end, within half a spacing.

    Returns a list of (J_c,) int arrays.
    """
    s = arc_length(centerline)
    h = np.median(np.diff(s))
    return [
        np.nonzero((s + L <= s[-1] + 0.5 * h) & (np.arange(len(s)) >= first))[0] for L in np.asarray(lengths, float)
    ]


def geometric_starts(centerline: np.ndarray, batch, c: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Initial guesses of kinds 0-2 for problems (c, j).

    Parameters
    ----------
    centerline : (M, 3) float, mm
    batch : DesignBatch
    c, j : (N,) int
        Configuration index and aorta position of each problem.

    Returns
    -------
    q0 : (N, 3, 4) float
    w0 : (N, 3, K, 2) float, 1/mm (not yet projected onto the bounds; the solver does it)
    """
    s, turn = curvature_integral(centerline)
    T, V, N = bishop_frames(centerline)
    R0 = np.stack([T[j], V[j], N[j]], axis=-1)  # (N, 3, 3), columns u, v, n
    sj = s[j]

    def mean_turn(a, b):
        ta = np.stack([np.interp(sj[:, None] + a, s, turn[:, k]) for k in range(2)], axis=-1)
        tb = np.stack([np.interp(sj[:, None] + b, s, turn[:, k]) for k in range(2)], axis=-1)
        return ta, tb

    start = batch.actuator_start[c]  # (N, K)
    length = batch.actuator_length[c]
    mask = batch.actuator_mask[c]
    L = batch.length[c]
    span = np.maximum(length, 1e-9)
    ta, tb = mean_turn(start, start + length)
    w_shape = (tb - ta) / span[..., None]
    nxt = np.concatenate([start[:, 1:], np.full((len(c), 1), np.inf)], axis=1)
    nxt = np.where(np.concatenate([mask[:, 1:], np.zeros((len(c), 1), bool)], axis=1), nxt, L[:, None])
    ta, tb = mean_turn(start, nxt)
    w_ext = (tb - ta) / span[..., None]
    w_shape = np.where(mask[..., None], w_shape, 0.0)
    w_ext = np.where(mask[..., None], w_ext, 0.0)

    end = np.stack([np.interp(np.minimum(sj + L, s[-1]), s, centerline[:, k]) for k in range(3)], axis=-1)
    chord = _unit(end - centerline[j])
    R_chord = _min_rotation(T[j], chord) @ R0
    q = matrix_to_quat(np.stack([R0, R0, R_chord], axis=1))
    w = np.stack([w_shape, w_ext, np.zeros_like(w_shape)], axis=1)
    return q, w


def neighbour_starts(
    c: np.ndarray, j: np.ndarray, best_q: np.ndarray, best_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Initial guesses of kinds 3-4: the solutions of the same configuration at ``j -/+ 1``.

    ``best_q`` (N, 4) and ``best_w`` (N, K, 2) are the current best per problem, in the same
    order as ``c``/``j``. A problem without that neighbour reuses its own solution.
    """
    order = np.lexsort((j, c))
    cs, js = c[order], j[order]
    i = np.arange(len(c))
    has_prev = np.r_[False, (cs[1:] == cs[:-1]) & (js[1:] == js[:-1] + 1)]
    has_next = np.r_[has_prev[1:], False]
    prev_sorted = np.where(has_prev, i - 1, i)
    next_sorted = np.where(has_next, i + 1, i)
    inv = np.empty_like(order)
    inv[order] = i
    prev = order[prev_sorted[inv]]
    nxt = order[next_sorted[inv]]
    return (np.stack([best_q[prev], best_q[nxt]], axis=1), np.stack([best_w[prev], best_w[nxt]], axis=1))
