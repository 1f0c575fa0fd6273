"""The configuration families as every figure draws them: their legend text, their colours,
and the order in which configurations are drawn (best score first).

Apart from :mod:`.figures` so that the large sweeps' score chart (:mod:`.score_chart`), which
the figures call, and the HTML report share them without importing the figures (nor, at import,
matplotlib).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["FAMILY_LABELS", "LABELLED_MAX", "family_handles", "score_order"]

#: Up to this many configurations every one gets a labelled bar (in the PNG and the HTML chart).
LABELLED_MAX = 150

#: Legend text of each configuration family.
FAMILY_LABELS = {
    1: "family 1: f-i-v-actuators",
    2: "family 2: f-i-actuators-v-actuators",
}
_FAMILY_COLORS = {1: "tab:blue", 2: "tab:orange"}
_OTHER_COLOR = "tab:gray"


def family_handles(families) -> list:
    """Legend patches for the families present (one ``other`` patch for any unknown family)."""
    from matplotlib.patches import Patch  # heavy: this module is imported by the HTML report too

    present = sorted({int(f) for f in np.asarray(families).reshape(-1).tolist()})
    handles = [Patch(color=_FAMILY_COLORS[f], label=FAMILY_LABELS[f]) for f in present if f in FAMILY_LABELS]
    if any(f not in FAMILY_LABELS for f in present):
        handles.append(Patch(color=_OTHER_COLOR, label="other"))
    return handles


def score_order(scores: ArrayLike) -> np.ndarray:
    """Order in which configurations are drawn: ascending score, NaN last.

    Parameters
    ----------
    scores : array_like, shape (C,)
        Score of each configuration (lower is better). NaN marks a
        configuration without a valid score.

    Returns
    -------
    numpy.ndarray, shape (C,), int
        Indices into ``scores``, best (lowest) first; NaN entries come last in
        their original order. The sort is stable, so ties keep input order.
    """
    s = np.asarray(scores, dtype=float).reshape(-1)
    key = np.where(np.isnan(s), np.inf, s)
    # Stable sort on (isnan, value) so that +inf scores still precede NaN.
    return np.lexsort((key, np.isnan(s))).astype(int)
