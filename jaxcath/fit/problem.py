"""Problem data: the arrays every lane of a sweep shares, and how one problem gathers its rows.

:class:`SweepData` holds the padded design rows and the stacked, padded aorta centre lines
(traced device arrays); :class:`Problem` is the geometry of problems, in either layout:
:func:`gather_lanes` gathers a chunk of problems straight into the lane-minor layout the solver
runs on, :func:`gather_problem` one problem for the per-problem reference kernel, and
:func:`to_lanes` moves a ``vmap``-ped one's lane axis last. Static sizes (:func:`window_size`,
the stacked length) are rounded up so that anatomies of similar size share one compiled program.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..catheter.kinematics import safe_norm
from ..polyline import arc_length
from .lane_chain import Chain

__all__ = [
    "SweepData",
    "make_sweep_data",
    "centerline_offsets",
    "window_size",
    "gather_lanes",
    "Problem",
    "Lanes",
    "gather_problem",
    "to_lanes",
]


class SweepData(NamedTuple):
    """Arrays shared by every lane of a sweep (traced; gathered per lane).

    part_length : (C, NP) mm; part_actuator : (C, NP) int; sample_part : (C, P) int;
    sample_s : (C, P) mm; sample_mask : (C, P) bool; kappa_max : (C, K) 1/mm;
    actuator_mask : (C, K) bool; length : (C,) mm;
    aorta : (M + T, 3) mm, the aorta centre line padded with its last point;
    aorta_s : (M + T,) mm, its arc length, padded with +inf (never inside a window).
    """

    part_length: jax.Array
    part_actuator: jax.Array
    sample_part: jax.Array
    sample_s: jax.Array
    sample_mask: jax.Array
    kappa_max: jax.Array
    actuator_mask: jax.Array
    length: jax.Array
    aorta: jax.Array
    aorta_s: jax.Array


#: Stacked centre-line lengths and window sizes are rounded up to these multiples (static shapes).
_AORTA_QUANTUM = 256
_WINDOW_QUANTUM = 4


def make_sweep_data(batch, centerline, window: int, dtype=jnp.float32, n_configs: int | None = None) -> SweepData:
    """Device arrays for a sweep from a :class:`~jaxcath.catheter.design.DesignBatch` and a centre line.

    ``centerline`` is one (M, 3) array (mm) or a sequence of them (a cohort): each is padded
    with ``window`` copies of its last point (arc length +inf), so no window reaches into the
    next patient; :func:`centerline_offsets` gives where each one starts. ``n_configs`` pads
    the configuration rows (repeating the first; no problem refers to them) so that sweeps of
    any subset of a design space have the same shapes, and so one compiled program.
    """
    cls = [np.asarray(centerline, float)] if np.ndim(centerline[0]) == 1 else [np.asarray(c, float) for c in centerline]
    pad_pts = np.concatenate([np.concatenate([cl, np.repeat(cl[-1:], window, axis=0)]) for cl in cls])
    pad_s = np.concatenate([np.concatenate([arc_length(cl), np.full(window, np.inf)]) for cl in cls])
    # round the length up so anatomies of similar size share one compiled program (and the
    # persistent cache): a new patient's sweep then skips compilation
    extra = -len(pad_pts) % _AORTA_QUANTUM
    pad_pts = np.concatenate([pad_pts, np.repeat(pad_pts[-1:], extra, axis=0)])
    pad_s = np.concatenate([pad_s, np.full(extra, np.inf)])
    extra_c = max(0, (n_configs or 0) - batch.n_configs)

    def rows(a):
        a = np.asarray(a)
        return np.concatenate([a, np.repeat(a[:1], extra_c, axis=0)]) if extra_c else a

    f = lambda a: jnp.asarray(rows(a), dtype)
    i = lambda a: jnp.asarray(rows(a), jnp.int32)
    b = lambda a: jnp.asarray(rows(a))
    return SweepData(
        f(batch.part_length),
        i(batch.part_actuator),
        i(batch.sample_part),
        f(batch.sample_s),
        b(batch.sample_mask),
        f(batch.kappa_max),
        b(batch.actuator_mask),
        f(batch.length),
        jnp.asarray(pad_pts, dtype),
        jnp.asarray(pad_s, dtype),
    )


def centerline_offsets(centerlines, window: int) -> np.ndarray:
    """(n,) int: where each centre line starts in :class:`SweepData`'s stacked ``aorta``."""
    sizes = np.array([len(c) + window for c in centerlines])
    return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


def window_size(length_max: float, centerline) -> int:
    """Static window length T: enough aorta points to cover the longest catheter.

    ``centerline``: one (M, 3) array or a sequence of them. T is the most points any window
    needs (those within ``length_max`` of arc length from its first point, which
    :func:`gather_problem` keeps), at least the nominal count for the median spacing, rounded
    up to a multiple of 4: anatomies resampled at the same spacing then share one program."""
    cls = [centerline] if np.ndim(centerline[0]) == 1 else centerline
    n = 2
    for c in cls:
        s = arc_length(np.asarray(c, float))
        need = np.searchsorted(s, s + length_max + 1e-3, side="right") - np.arange(len(s))
        nominal = int(np.ceil(length_max / max(float(np.median(np.diff(s))), 1e-6))) + 1
        n = max(n, int(need.max()), nominal)
    return -(-n // _WINDOW_QUANTUM) * _WINDOW_QUANTUM


class Problem(NamedTuple):
    """The geometry of problems, gathered from :class:`SweepData`: one type, two layouts.

    One problem (:func:`gather_problem`): chain : :class:`~jaxcath.fit.lane_chain.Chain`
    (part_length (NP,) mm, part_actuator (NP,) int, sample_part (P,) int, sample_s (P,) mm);
    pmask : (P,) bool; kappa_max : (K,) 1/mm; amask : (K,) bool; origin : (3,) mm;
    direction : (3,); window : (T, 3) mm; qmask : (T,) bool.

    B problems, lane axis last (:func:`gather_lanes`, :func:`to_lanes`; what the lane kernels
    take): every field gains a trailing (B,), and the window is (3, T, B).
    """

    chain: Chain
    pmask: jax.Array
    kappa_max: jax.Array
    amask: jax.Array
    origin: jax.Array
    direction: jax.Array
    window: jax.Array
    qmask: jax.Array


#: The lane-minor layout's name for :class:`Problem` (the same type, lane axis last).
Lanes = Problem


def to_lanes(pb: Problem) -> Problem:
    """A ``vmap``-ped :class:`Problem` (lane axis first) in lane-minor layout: the lane axis
    moved last, and the window's point axis (B, T, 3) -> (3, T, B)."""
    lanes = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), pb)
    return lanes._replace(window=jnp.transpose(pb.window, (2, 1, 0)))


def gather_lanes(data: SweepData, c: jax.Array, j: jax.Array, T: int, P: int | None = None) -> Problem:
    """:class:`Problem` of problems (configuration c (B,), window start j (B,)):
    :func:`gather_problem`'s fields, gathered straight into lane-minor layout. ``P``
    (static) keeps only the first P catheter samples: a size class whose configurations all
    have at most P (their samples come first, the padding after).

    Equal to ``to_lanes(vmap(gather_problem))`` (tested), but without its transposes: XLA:CPU
    fused those into the nearest-vertex kernels outside the solver's loops, which then ran 10x
    slower than inside them.
    """

    def cols(x):  # rows (C, n) of configurations c -> (n, B): one scalar gather, lane-minor
        n = x.shape[1]
        return jnp.take(x.reshape(-1), c[None] * n + jnp.arange(n, dtype=c.dtype)[:, None], mode="clip")

    idx = j[None] + jnp.arange(T, dtype=j.dtype)[:, None]  # (T, B)
    aorta_t = data.aorta.T  # (3, M)
    window = jnp.stack([jnp.take(aorta_t[k], idx, mode="clip") for k in range(3)])  # (3, T, B)
    ws = jnp.take(data.aorta_s, idx, mode="clip") - data.aorta_s[j][None]
    qmask = ws <= data.length[c][None] + 1e-3
    d = jnp.take(aorta_t, j + 1, axis=1) - jnp.take(aorta_t, j, axis=1)
    # a class's leading samples; all of them without a slice op (the full program stays the same)
    first = (lambda x: x) if P is None or P >= data.sample_s.shape[1] else (lambda x: x[:, :P])
    chain = Chain(
        cols(data.part_length), cols(data.part_actuator), cols(first(data.sample_part)), cols(first(data.sample_s))
    )
    lanes = Problem(
        chain,
        cols(first(data.sample_mask)),
        cols(data.kappa_max),
        cols(data.actuator_mask),
        window[:, 0],
        d / safe_norm(d, axis=0),
        window,
        qmask,
    )
    # why: stored once; fused into the first nearest-vertex pass, the masks were recomputed
    # for every (point, window point) pair
    return jax.lax.optimization_barrier(lanes)


def gather_problem(data: SweepData, c: jax.Array, j: jax.Array, T: int) -> Problem:
    """Rows of configuration ``c`` and the aorta window ``C2,r`` starting at point ``j``."""
    win = jax.lax.dynamic_slice_in_dim(data.aorta, j, T, axis=0)
    ws = jax.lax.dynamic_slice_in_dim(data.aorta_s, j, T) - data.aorta_s[j]
    qmask = ws <= data.length[c] + 1e-3
    d = data.aorta[j + 1] - data.aorta[j]
    return Problem(
        Chain(data.part_length[c], data.part_actuator[c], data.sample_part[c], data.sample_s[c]),
        data.sample_mask[c],
        data.kappa_max[c],
        data.actuator_mask[c],
        win[0],
        d / safe_norm(d),
        win,
        qmask,
    )
