"""What the figures and the HTML report plot along the path, per problem: where its catheter's
proximal end is (mm of centre line) and the bending it needs (rad). Plain numpy, apart from
the drawing modules, so that the HTML report does not load matplotlib."""

from __future__ import annotations

import numpy as np

from ..polyline import arc_length
from ..study.score import bending_terms, curvature

__all__ = ["problem_bending", "positions_mm"]


def problem_bending(result) -> np.ndarray:
    """(N,) rad: the bending each problem needs, ``max_k |w_k| L_k`` over its actuators
    (``w`` (N, K, 2) in 1/mm, ``L`` (C, K) mm; 0 for a catheter without actuators)."""
    w = np.asarray(result.w, float)
    if w.size == 0:
        return np.zeros(len(result.c))
    b = result.batch
    terms = bending_terms(
        np.asarray(b.actuator_length, float)[result.c], np.nan_to_num(curvature(w)), b.actuator_mask[result.c]
    )
    return np.max(terms, axis=1, initial=0.0)


def positions_mm(result) -> np.ndarray:
    """(N,) mm: arc length of each problem's proximal end q_j along the centre line."""
    s = arc_length(np.asarray(result.aorta.centerline, float))
    return s[np.asarray(result.j, int)] if len(result.j) else np.zeros(0)
