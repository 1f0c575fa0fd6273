"""Eq. (11): characterise and rank configurations, trusting only sound fits.

A configuration is ranked only when every one of its problems ended finite and feasible (status
converged or iteration limit, finite objective and penetration). One with a non-finite or
infeasible fit keeps its d_p and theta for inspection but gets no score and no rank, and
``problems_failed`` says how many of its problems failed; it also stays out of eq. (11)'s
normalisers, so it cannot shift the scores of the sound ones. A configuration longer than the
aorta has no positions and no score either (``positions`` 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fit.solution import usable

__all__ = ["Scores", "score_configurations", "normalisers", "failed_problems"]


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
    kappa = np.hypot(w[..., 0], w[..., 1])  # (N, K)
    kmax = np.zeros((C, K))
    np.maximum.at(kmax, c, np.where(batch.actuator_mask[c], np.nan_to_num(kappa, nan=np.inf), 0.0))
    with np.errstate(divide="ignore"):
        r_min = np.where(kmax > 0, 1.0 / np.maximum(kmax, 1e-300), np.inf)
    with np.errstate(invalid="ignore"):
        theta = np.max(batch.actuator_length * kmax, axis=1)
    theta = np.where((n_pos == 0) | ~np.isfinite(theta), np.nan, theta)
    ranked = (n_pos > 0) & (n_failed == 0) & np.isfinite(d_p) & np.isfinite(theta)

    def norm(x):
        m = _ranked_max(x, ranked)
        return x / m if m > 0 else np.zeros_like(x)

    score = np.where(ranked, alpha * norm(d_p) + beta * norm(theta), np.nan)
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
