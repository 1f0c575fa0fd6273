"""Eq. (11): characterise and rank configurations, trusting only sound fits.

A configuration is ranked only when every one of its problems ended finite and feasible (status
converged or iteration limit, finite objective and penetration). One with a non-finite or
infeasible fit keeps its d_p and theta for inspection but gets no score and no rank, and
``problems_failed`` says how many of its problems failed; it also stays out of eq. (11)'s
normalisers, so it cannot shift the scores of the sound ones. A configuration longer than the
aorta has no positions and no score either (``positions`` 0).

**Each formula once.** Eq. (11) is :func:`score_of` and theta's terms ``L_k |w_k|`` are
:func:`bending_terms`; the ranking here, ``study.sensitivity`` and ``study.optimize`` (which
differentiate them) all call these two. Both are written for one configuration (or
elementwise) with operators only, so numpy in gives numpy out (the ranking stays float64 on the
host, whatever JAX's precision) and jax in is traced (``jax.grad``, ``jacfwd``, ``vmap``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..catheter.kinematics import safe_norm
from ..fit.solution import usable

__all__ = [
    "Scores",
    "score_configurations",
    "normalisers",
    "failed_problems",
    "score_of",
    "score_partials",
    "curvature",
    "bending_terms",
]


def _is_jax(*xs) -> bool:
    # tracers are jax.Array too: inside jit/grad/vmap the jax branch is taken
    return any(isinstance(x, jax.Array) for x in xs)


def _share(x, ref):
    """``x / ref``, and 0 where ``ref`` is 0 (no ranked configuration touches the wall, or none
    bends: that term of eq. (11) then drops out). The inner ``where`` keeps the gradient finite
    at ``ref = 0``."""
    where = jnp.where if _is_jax(x, ref) else np.where
    live = ref > 0
    return where(live, x / where(live, ref, 1.0), 0.0)


def score_of(d, theta, d_ref, theta_ref, alpha, beta):
    """Eq. (11): ``S = alpha d_p / d_ref + beta theta / theta_ref`` of one configuration, or
    elementwise (broadcasting).

    Parameters
    ----------
    d : float or array, mm
        ``d_p = sqrt(sum_j d_pj)``.
    theta : float or array, rad
        ``max_k L_k / R_k,min`` (the largest of :func:`bending_terms`).
    d_ref, theta_ref : float or array, mm and rad
        The normalisers (:func:`normalisers`: the largest over the ranked set); a normaliser of
        0 drops its term.
    alpha, beta : float
        The weights.

    Returns
    -------
    float or array
        The score; numpy for numpy inputs, a jax array (differentiable) for jax inputs.
    """
    return alpha * _share(d, d_ref) + beta * _share(theta, theta_ref)


def score_partials(d, theta, d_ref, theta_ref, alpha, beta) -> tuple[np.ndarray, np.ndarray]:
    """``dS/dd_p`` and ``dS/dtheta`` of :func:`score_of` (``jax.grad``, elementwise over d and
    theta (n,); normalisers and weights scalars, held fixed): what the gradients of d_p and theta
    are chained through. Returns two (n,) float64 numpy arrays, in JAX's precision (float64 in
    64-bit mode, which the gradient commands turn on)."""
    d, theta = (jnp.asarray(np.asarray(x, np.float64)) for x in (d, theta))
    grad = jax.grad(score_of, argnums=(0, 1))
    gd, gt = jax.vmap(grad, in_axes=(0, 0, None, None, None, None))(d, theta, d_ref, theta_ref, alpha, beta)
    return np.asarray(gd, np.float64), np.asarray(gt, np.float64)


def curvature(w):
    """``|w|`` (1/mm) of bending vectors w (..., 2): ``np.hypot`` on the host, the
    gradient-safe ``safe_norm`` (zero gradient at w = 0) when traced by jax."""
    if _is_jax(w):
        return safe_norm(w, axis=-1)
    return np.hypot(w[..., 0], w[..., 1])


def bending_terms(length, kappa, mask):
    """theta's terms ``L_k / R_k = L_k kappa_k`` (rad), elementwise: theta is their maximum
    over a configuration's actuators and positions (with R_k,min = 1 / max_j kappa_kj), the
    sensitivity differentiates the maximiser and the optimisation takes a smooth maximum.

    Parameters
    ----------
    length : (..., K) float, mm
        Actuator lengths ``L_k``.
    kappa : (..., K) float, 1/mm
        Curvatures (:func:`curvature` of the bending vectors), one position's or their
        maximum over positions.
    mask : (..., K) bool
        Real actuators; padding slots give 0.

    Returns
    -------
    (..., K) float, rad; numpy or jax as the inputs.
    """
    where = jnp.where if _is_jax(length, kappa, mask) else np.where
    return where(mask, length * kappa, 0.0)


@dataclass(frozen=True)
class Scores:
    """Eq. (11) per configuration (numpy, (C,) unless noted).

    d_p : mm, ``sqrt(sum_j d_pj)``; theta : rad, ``max_k L_k / R_k,min``; r_min : (C, K) mm
    (inf for a straight or absent actuator); score : eq. (11), NaN when not ranked; ranked :
    bool; rank : 1 = best by ascending score, the unranked after them in configuration order;
    positions : number of positions; problems_failed : problems with non-finite or infeasible fits.
    """

    d_p: np.ndarray
    theta: np.ndarray
    r_min: np.ndarray
    score: np.ndarray
    rank: np.ndarray
    ranked: np.ndarray
    positions: np.ndarray
    problems_failed: np.ndarray

    @property
    def order(self) -> np.ndarray:
        """Configuration indices, best first (the unranked last)."""
        return np.argsort(self.rank, kind="stable")


def _ranked_max(x: np.ndarray, ranked: np.ndarray) -> float:
    return float(np.max(x[ranked])) if ranked.any() else 0.0


def normalisers(scores: Scores) -> tuple[float, float]:
    """Eq. (11)'s normalisers of a ranking: the largest d_p (mm) and theta (rad) over the ranked
    configurations (0 where none is ranked)."""
    return _ranked_max(scores.d_p, scores.ranked), _ranked_max(scores.theta, scores.ranked)


def failed_problems(status: np.ndarray, objective: np.ndarray, penetration: np.ndarray) -> np.ndarray:
    """(N,) bool: problems whose fit cannot be trusted (non-finite or infeasible), or whose
    penetration could not be measured."""
    return ~usable(objective, np.asarray(status)) | ~np.isfinite(penetration)


def score_configurations(
    batch,
    c: np.ndarray,
    penetration: np.ndarray,
    w: np.ndarray,
    alpha: float = 0.7,
    beta: float = 0.3,
    failed: np.ndarray | None = None,
) -> Scores:
    """Scores of every configuration.

    Parameters
    ----------
    batch : DesignBatch
    c : (N,) int
        Configuration of each problem.
    penetration : (N,) float, mm^2
        ``d_pj`` per problem (eq. 10); NaN where the mesh could not be posed.
    w : (N, K, 2) float, 1/mm
        Bending vectors at the solutions.
    alpha, beta : float
        Weights of eq. (11).
    failed : (N,) bool, optional
        Problems whose fit failed (:func:`failed_problems`); default: those with a non-finite
        penetration or bending vector.

    Returns
    -------
    Scores
    """
    C, K = batch.actuator_length.shape
    c = np.asarray(c)
    if failed is None:
        failed = ~np.isfinite(penetration) | ~np.all(np.isfinite(w), axis=(1, 2))
    n_pos = np.bincount(c, minlength=C)
    n_failed = np.bincount(c, weights=np.asarray(failed, float), minlength=C).astype(np.int64)
    d_p = np.sqrt(np.bincount(c, weights=np.nan_to_num(penetration, nan=0.0), minlength=C))
    bad = np.bincount(c, weights=~np.isfinite(penetration), minlength=C) > 0
    d_p = np.where(bad | (n_pos == 0), np.nan, d_p)
    kappa = curvature(w)  # (N, K)
    kmax = np.zeros((C, K))
    np.maximum.at(kmax, c, np.where(batch.actuator_mask[c], np.nan_to_num(kappa, nan=np.inf), 0.0))
    with np.errstate(divide="ignore"):
        r_min = np.where(kmax > 0, 1.0 / np.maximum(kmax, 1e-300), np.inf)
    # L_k kappa_max,k = max_j L_k kappa_kj exactly (rounding is monotone), so this is the
    # largest bending term over positions and actuators
    with np.errstate(invalid="ignore"):
        theta = np.max(bending_terms(batch.actuator_length, kmax, batch.actuator_mask), axis=1)
    theta = np.where((n_pos == 0) | ~np.isfinite(theta), np.nan, theta)
    ranked = (n_pos > 0) & (n_failed == 0) & np.isfinite(d_p) & np.isfinite(theta)
    d_ref, theta_ref = _ranked_max(d_p, ranked), _ranked_max(theta, ranked)
    with np.errstate(invalid="ignore"):  # the unranked may hold NaN
        score = np.where(ranked, score_of(d_p, theta, d_ref, theta_ref, alpha, beta), np.nan)
    order = np.argsort(np.where(ranked, score, np.inf), kind="stable")
    rank = np.empty(C, np.int64)
    rank[order] = np.arange(1, C + 1)
    return Scores(
        d_p=d_p,
        theta=theta,
        r_min=r_min,
        score=score,
        rank=rank,
        ranked=ranked,
        positions=n_pos,
        problems_failed=n_failed,
    )
