"""The figures of a run folder, from a :class:`~jaxcath.study.sweep.SweepResult`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..polyline import arc_length
from ..study.score import bending_terms, curvature
from .figures import plot_aorta_3d, plot_profiles, plot_scores

#: File names of the figures in a run folder.
FIGURES = ("scores.png", "aorta_3d.png", "profiles.png")


def _catheters_at(result, ci: int, label: str, color: str, n: int = 4) -> list[dict]:
    rows = np.nonzero(result.c == ci)[0]  # configuration ci's problems, positions in order
    if len(rows) == 0:
        return []
    picks = rows[np.unique(np.linspace(0, len(rows) - 1, n).round().astype(int))]
    # same label: the legend shows it once; points recomputed from the solutions
    return [{"label": label, "color": color, "points": p} for p in result.catheter_points(picks)]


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


def make_figures(result, folder: Path, top: int = 5) -> list[Path]:
    """Write the score chart, the 3-D view (best and worst configuration at several
    positions) and the penetration / bending profiles of the ``top`` configurations."""
    folder = Path(folder)
    b, s = result.batch, result.scores
    title = f"{result.aorta.name}: {b.n_configs} configurations, {result.n_problems} problems"
    plot_scores(b.names, b.family, s.score, folder / FIGURES[0], title=title)

    order = s.order
    scored = [int(i) for i in order if np.isfinite(s.score[i])]  # NaN: no positions here
    best, worst = (scored[0], scored[-1]) if scored else (int(order[0]), int(order[0]))
    cats = _catheters_at(result, best, f"best: {b.names[best]}", "tab:green")
    if worst != best:
        cats += _catheters_at(result, worst, f"worst: {b.names[worst]}", "tab:red")
    plot_aorta_3d(
        result.aorta.vertices,
        result.aorta.faces,
        result.aorta.centerline,
        cats,
        folder / FIGURES[1],
        title=f"{result.aorta.name}: best and worst configuration",
    )

    pos_all, bend_all = positions_mm(result), problem_bending(result)
    pos, pen, bend, labels = [], [], [], []
    for ci in order[:top]:
        rows = np.nonzero(result.c == ci)[0]  # positions in order
        pos.append(pos_all[rows])
        pen.append(np.asarray(result.penetration)[rows])
        bend.append(bend_all[rows])
        labels.append(f"#{s.rank[ci]} {b.names[ci]}")
    plot_profiles(
        pos,
        pen,
        bend,
        labels,
        folder / FIGURES[2],
        title="penetration d_pj (eq. 10) and required bending max_k L_k/R_k along the path",
    )
    return [folder / f for f in FIGURES]
