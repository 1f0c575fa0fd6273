"""The score chart of a large sweep: the best configurations labelled, the rest as a distribution.

Beyond about 150 configurations one labelled bar per configuration is unreadable (1,001 labels
overlap), so :func:`~jaxcath.report.figures.plot_scores` hands large sweeps here: the ``top``
best as labelled bars, and every ranked configuration's score as a distribution per family
(a box with its quartiles and a strip of points), with the counts and the unscored ones named.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .families import _FAMILY_COLORS, _OTHER_COLOR, LABELLED_MAX, family_handles, score_order

__all__ = ["LABELLED_MAX", "plot_scores_large"]


def plot_scores_large(
    names: list[str], fam: np.ndarray, s: np.ndarray, out, title: str | None = None, top: int = 40
) -> None:
    """Two panels: the ``top`` best configurations as labelled bars, and the scores of all of
    them per family (box and strip); NaN scores are counted in the panel's title.

    Parameters as :func:`~jaxcath.report.figures.plot_scores` (already checked), ``out`` a Path.
    """
    order = score_order(s)
    finite = np.isfinite(s)
    best = [i for i in order if finite[i]][:top]
    fig = Figure(figsize=(22, 6), dpi=150)
    ax, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 1]})
    try:
        x = np.arange(len(best))
        ax.bar(
            x, s[best], width=0.8, color=[_FAMILY_COLORS.get(int(fam[i]), _OTHER_COLOR) for i in best], edgecolor="none"
        )
        ax.set_xticks(x)
        ax.set_xticklabels([names[i] for i in best], rotation=90, fontsize=7)
        ax.set_xlim(-0.6, max(len(best), 1) - 0.4)
        if best:
            ax.set_ylim(0.0, 1.05 * max(float(s[best].max()), 1e-12))
        ax.set_ylabel("score S (eq. 11)")
        ax.set_xlabel(f"the {len(best)} best of {len(s)} configurations (sorted by score)")
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        present = sorted({int(f) for f in fam.tolist()})
        ax.legend(handles=family_handles(fam), loc="upper left")
        groups, labels = [], []
        for f in present:
            v = s[(fam == f) & finite]
            groups.append(v)
            labels.append(f"family {f}\n({len(v)})")
        rng = np.random.default_rng(0)  # a fixed jitter: the same figure run after run
        for k, v in enumerate(groups):
            if len(v):
                bx.boxplot(v, positions=[k], widths=0.5, showfliers=False)
                bx.plot(
                    k + rng.uniform(-0.18, 0.18, len(v)),
                    v,
                    ".",
                    ms=2,
                    alpha=0.4,
                    color=_FAMILY_COLORS.get(present[k], _OTHER_COLOR),
                )
        bx.set_xticks(range(len(labels)), labels)
        bx.set_ylabel("score S, every ranked configuration")
        n_nan = int((~finite).sum())
        bx.set_title(
            f"distribution per family; {n_nan} without a score" if n_nan else "distribution per family", fontsize=9
        )
        bx.grid(axis="y", alpha=0.3)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(out, dpi=150)
    finally:
        fig.clear()
