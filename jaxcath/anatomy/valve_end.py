"""Which end of a main path is the aortic valve: three cues that vote (step 6 of the centre line).

Used by :func:`jaxcath.anatomy.centerline.extract_centerline` on the path between the two widest
vessel ends, and by :func:`jaxcath.anatomy.load.orient_centerline` on a given centre line. The
cues, each of which may abstain: *branches* (the main path reaches a side-branch opening sooner
from the root: the ascending aorta is short, ~50-80 mm to the first arch branch, the descending
aorta long; clear at a factor 1.5), *arch* (the sharpest turn of the path, over 90 degrees in 80
mm, is nearer the root; clear at a factor 1.3) and *width* (the root is wider; clear at 5%). The
majority wins, a tie goes to the arch, then the branches. Host-side numpy.
"""

from __future__ import annotations

import numpy as np

from ..polyline import arc_length

__all__ = ["arch_apex", "valve_votes", "choose_valve"]

_RATIO_CLEAR = 1.5  # branch-distance ratio above which the branch rule decides the valve end


def arch_apex(path: np.ndarray, half_window_mm: float = 40.0) -> tuple[float, float]:
    """Where a centre line turns most: the aortic arch.

    Parameters
    ----------
    path : (n, 3) float, mm
        Smoothed main path.
    half_window_mm : float, mm
        The turn at s is the angle between the tangents at ``s -/+ half_window_mm``.

    Returns
    -------
    s_apex : float, mm
        Arc length of the sharpest turn (NaN if the path is shorter than a window).
    angle : float, rad
        That turn.
    """
    s = arc_length(path)
    if s[-1] < 2 * half_window_mm + 1e-9:
        return float("nan"), 0.0
    t = np.gradient(path, s, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    si = s[(s >= half_window_mm) & (s <= s[-1] - half_window_mm)]
    at = lambda q: np.stack([np.interp(q, s, t[:, k]) for k in range(3)], axis=-1)
    a, b = at(si - half_window_mm), at(si + half_window_mm)
    cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    i = int(np.argmax(ang))
    return float(si[i]), float(ang[i])


def valve_votes(
    r0: float, r1: float, s_open: np.ndarray, length: float, n_other: int = 0, path: np.ndarray | None = None
) -> tuple[dict[str, int | None], list[str]]:
    """The three cues of :func:`choose_valve`: ``{"branches"|"arch"|"width": 0, 1 or None}``
    (which end each takes as the valve; None = cannot tell) and one phrase per cue."""
    votes: dict[str, int | None] = {}
    words: list[str] = []
    if len(s_open):
        d0, d1 = float(s_open.min()), float(length - s_open.max())
        clear = max(d0, d1) / max(min(d0, d1), 1e-9) >= _RATIO_CLEAR
        votes["branches"] = (0 if d0 < d1 else 1) if clear else None
        words.append(
            f"branches: first side branch {min(d0, d1):.0f} vs {max(d0, d1):.0f} mm from the two ends "
            f"({len(s_open)} on the {length:.0f} mm path{'' if clear else '; too close to tell'})"
        )
    else:
        votes["branches"] = None
        words.append(f"branches: none on the main path ({n_other} other end(s))")
    if path is not None:
        s_apex, angle = arch_apex(path)
        if np.isfinite(s_apex) and angle > np.pi / 2:
            d0, d1 = s_apex, length - s_apex
            clear = max(d0, d1) / max(min(d0, d1), 1e-9) >= 1.3
            votes["arch"] = (0 if d0 < d1 else 1) if clear else None
            words.append(
                f"arch: a {np.degrees(angle):.0f} deg turn {min(d0, d1):.0f} vs {max(d0, d1):.0f} mm "
                f"from the two ends{'' if clear else ', too central to tell'}"
            )
        else:
            votes["arch"] = None
            words.append("arch: no turn over 90 deg")
    clear_w = abs(r0 - r1) > 0.05 * max(r0, r1)
    votes["width"] = (0 if r0 > r1 else 1) if clear_w else None
    words.append(f"width: {max(r0, r1):.1f} vs {min(r0, r1):.1f} mm{'' if clear_w else ', too close to tell'}")
    return votes, words


def choose_valve(
    r0: float, r1: float, s_open: np.ndarray, length: float, n_other: int, path: np.ndarray | None = None
) -> tuple[int, str]:
    """Which of the two main ends (0 or 1) is the valve, and the reason in words.

    Three cues vote; each may abstain when it cannot tell:
    - *branches*: the ascending aorta is short and branch-free, so the valve end is the one
      nearer a side-branch opening (clear when the distances differ by ``_RATIO_CLEAR``);
    - *arch*: the sharpest turn of the path (the arch, > 90 deg over 80 mm) is nearer the
      valve end (clear at a ratio of 1.3);
    - *width*: the aortic root is wider than the descending or abdominal aorta (> 5%).
    The majority wins; a tie goes to the arch, then the branches. A single cue can be fooled
    (a wall hole capped as a "branch", abdominal branches near the access end), three rarely.

    Parameters
    ----------
    r0, r1 : float, mm
        Lumen radius near end 0 and end 1.
    s_open : (k,) float, mm
        Arc lengths (from end 0) of the side-branch openings along the main path.
    length : float, mm
        Main path length.
    n_other : int
        Number of other vessel ends (for the message).
    path : (n, 3) float, mm, optional
        The smoothed main path from end 0, for the arch cue (abstains without it).
    """
    votes, words = valve_votes(r0, r1, s_open, length, n_other, path)
    cast = {k: v for k, v in votes.items() if v is not None}
    if not cast:
        near = 0 if not len(s_open) or s_open.min() < length - s_open.max() else 1
        return near, (
            "ambiguous: no cue decides (" + "; ".join(words) + "); the end nearer a branch is taken; "
            "pass --start and --end seed points to be sure"
        )
    n1 = sum(cast.values())
    n0 = len(cast) - n1
    if n0 != n1:
        choice = 0 if n0 > n1 else 1
    else:
        choice = cast["arch"] if "arch" in cast else cast["branches"]  # 1-1: arch, else branches
    agree = [k for k, v in cast.items() if v == choice]
    return choice, f"valve by {' + '.join(agree)} ({len(agree)} of {len(votes)} cues): " + "; ".join(words)
