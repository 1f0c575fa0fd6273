"""A sweep in blocks of configurations: results leave memory as each block is done.

:func:`block_ranges` cuts the configurations into blocks of ``output.block_configs``;
:func:`solve_block` runs stages 3-6 of :mod:`.stages` (starts, neighbour passes, roll gauge,
eq. (10)) on one block's problems. Every block uses the sweep's one compiled program (its
problems are a subset of the sweep's padded data), and each lane's arithmetic does not depend
on the others, so a block's results are the same bits whichever blocks run with it, in this
process or another: a resumed or distributed sweep equals an uninterrupted one.

A block's results travel as grids (:func:`to_grids`, the ``(C, J, ...)`` layout of
:data:`GRID_FIELDS`, which the run folder's ``results.zarr`` and ``trajectories.npz`` hold) and
come back as flat per-problem arrays (:func:`from_grids`). Catheter points are not kept: they
are a function of the solution and the design (:func:`catheter_points`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..catheter.kinematics import paper_eta, w_to_radius_eta
from ..catheter.mesh import pack_meshes
from ..config import SweepConfig
from ..fit.solution import STATUS_NAMES
from ..polyline import arc_length
from .penetration import penetrate
from .stages import Problems, _centerlines, fix_roll, neighbour_pass, solve_starts

__all__ = [
    "GRID_FIELDS",
    "BlockResult",
    "block_ranges",
    "grid_slots",
    "positions_padded",
    "solve_block",
    "to_grids",
    "from_grids",
    "catheter_points",
    "concat_blocks",
]

#: Grid arrays of a sweep's results, name -> (dtype, fill value, trailing shape: "" scalar,
#: "4" quaternion, "K" per actuator, "K2" bending vector); shape (C, J) + trailing.
GRID_FIELDS = {
    "position_index": ("int64", -1, ""),
    "position_mm": ("float64", np.nan, ""),
    "valid": ("bool", False, ""),
    "objective": ("float64", np.nan, ""),
    "objective_solver": ("float64", np.nan, ""),
    "penetration": ("float64", np.nan, ""),
    "n_outside": ("int64", 0, ""),
    "n_past_end": ("int64", 0, ""),
    "quaternion": ("float64", np.nan, "4"),
    "radius": ("float64", np.nan, "K"),
    "eta": ("float64", np.nan, "K"),
    "bending_vector": ("float64", np.nan, "K2"),
    "status": ("int64", -1, ""),
    "start_kind": ("int64", -1, ""),
    "constraint": ("float64", np.nan, ""),
}


def trailing_shape(kind: str, K: int) -> tuple[int, ...]:
    return {"": (), "4": (4,), "K": (K,), "K2": (K, 2)}[kind]


class BlockResult(NamedTuple):
    """Flat per-problem results of consecutive configurations, configuration-major (float64 and
    int64, as stored). c, j : (N,) configuration and position index; q : (N, 4); w : (N, K, 2)
    1/mm; objective, solver_objective, constraint : (N,); status, start_kind : (N,);
    penetration : (N,) mm^2; n_outside : (N,) catheter vertices outside the wall; n_past_end :
    (N,) vertices past a vessel end (not penetration)."""

    c: np.ndarray
    j: np.ndarray
    q: np.ndarray
    w: np.ndarray
    objective: np.ndarray
    solver_objective: np.ndarray
    constraint: np.ndarray
    status: np.ndarray
    start_kind: np.ndarray
    penetration: np.ndarray
    n_outside: np.ndarray
    n_past_end: np.ndarray


def block_ranges(n_configs: int, block_configs: int) -> list[slice]:
    """Consecutive configuration rows of each block."""
    return [slice(lo, min(lo + block_configs, n_configs)) for lo in range(0, n_configs, block_configs)]


def solve_block(
    cfg: SweepConfig, problems: Problems, solver, scene, rows: slice, pads: dict, progress=None
) -> tuple[BlockResult, dict]:
    """Stages 3-6 on the problems of configurations ``rows`` (one patient's ``problems``).

    Returns the block's results and its record: ``lanes``, ``lane_status_counts`` (by status
    code) and ``timings_s`` (``fit``, ``meshes``, ``penetration``).
    """
    t0 = time.perf_counter()
    sub = problems.subset((problems.c >= rows.start) & (problems.c < rows.stop))
    fits = solve_starts(cfg, sub, solver, progress)
    for _ in range(cfg.fit.neighbour_passes):
        fits = neighbour_pass(cfg, sub, solver, fits, progress)
    best = fix_roll(sub, fits.best)
    t1 = time.perf_counter()
    meshes = pack_meshes(problems.configs[rows], cfg.design.mesh_resolution_mm, n_vertices=pads["V"], n_rings=pads["R"])
    t2 = time.perf_counter()
    cl = problems.centerlines[0]
    pen, n_out, n_past = penetrate(
        cfg, scene, meshes, problems.batch, sub.c, cl[sub.j], best, problems.dtype, cl, mesh_index=sub.c - rows.start
    )
    t3 = time.perf_counter()
    f8 = lambda a: np.asarray(a, np.float64)
    i8 = lambda a: np.asarray(a, np.int64)
    blk = BlockResult(
        i8(sub.c),
        i8(sub.j),
        f8(best.q),
        f8(best.w),
        f8(best.objective),
        f8(best.solver_objective),
        f8(best.constraint),
        i8(best.status),
        i8(fits.start_kind),
        f8(pen),
        i8(n_out),
        i8(n_past),
    )
    counts = {str(k): int(np.sum(fits.lane_status == k)) for k in STATUS_NAMES}
    record = {
        "lanes": int(len(fits.lane_status)),
        "lane_status_counts": counts,
        "problems": int(sub.n),
        "timings_s": {"fit": round(t1 - t0, 4), "meshes": round(t2 - t1, 4), "penetration": round(t3 - t2, 4)},
    }
    return blk, record


def grid_slots(c: np.ndarray, C: int) -> np.ndarray:
    """(N,) each problem's position slot in its configuration's row of a (C, J) grid (problems
    configuration-major, positions in order)."""
    counts = np.bincount(np.asarray(c, np.int64), minlength=C)
    return np.concatenate([np.arange(n) for n in counts]) if len(c) else np.zeros(0, np.int64)


def positions_padded(c: np.ndarray, C: int) -> int:
    """J, the grids' position axis: the most positions any configuration has (at least 1)."""
    return max(1, int(np.bincount(np.asarray(c, np.int64), minlength=C).max())) if len(c) else 1


def to_grids(blk: BlockResult, batch, centerline: np.ndarray, rows: slice, J: int) -> dict[str, np.ndarray]:
    """The :data:`GRID_FIELDS` arrays (rows, J, ...) of a block of configurations ``rows``."""
    C = rows.stop - rows.start
    K = batch.actuator_length.shape[1]
    local = blk.c - rows.start
    slot = grid_slots(local, C)
    radius, _ = w_to_radius_eta(blk.w)
    mask = batch.actuator_mask[blk.c]
    s = arc_length(np.asarray(centerline, float))
    values = {
        "position_index": blk.j,
        "position_mm": s[blk.j],
        "valid": np.ones(len(local), bool),
        "objective": blk.objective,
        "objective_solver": blk.solver_objective,
        "penetration": blk.penetration,
        "n_outside": blk.n_outside,
        "n_past_end": blk.n_past_end,
        "quaternion": blk.q,
        "radius": np.where(mask, radius, np.nan),
        "eta": paper_eta(blk.w, mask),
        "bending_vector": blk.w,
        "status": blk.status,
        "start_kind": blk.start_kind,
        "constraint": blk.constraint,
    }
    out = {}
    for name, (dtype, fill, kind) in GRID_FIELDS.items():
        g = np.full((C, J) + trailing_shape(kind, K), fill, dtype)
        g[local, slot] = values[name]
        out[name] = g
    return out


def from_grids(grids: dict[str, np.ndarray], rows: slice) -> BlockResult:
    """The flat results of a block's grids (configuration-major, positions in order)."""
    v = grids["valid"]
    c = (np.nonzero(v)[0] + rows.start).astype(np.int64)
    g = lambda name: np.asarray(grids[name])[v]
    return BlockResult(
        c,
        g("position_index"),
        g("quaternion"),
        g("bending_vector"),
        g("objective"),
        g("objective_solver"),
        g("constraint"),
        g("status"),
        g("start_kind"),
        g("penetration"),
        g("n_outside"),
        g("n_past_end") if "n_past_end" in grids else np.zeros(int(v.sum()), np.int64),
    )  # older stores


def concat_blocks(blocks: list[BlockResult], K: int) -> BlockResult:
    """One :class:`BlockResult` of several, in order."""
    if not blocks:
        z = np.zeros(0)
        return BlockResult(
            z.astype(np.int64),
            z.astype(np.int64),
            np.zeros((0, 4)),
            np.zeros((0, K, 2)),
            z,
            z,
            z,
            z.astype(np.int64),
            z.astype(np.int64),
            z,
            z.astype(np.int64),
            z.astype(np.int64),
        )
    return BlockResult(*(np.concatenate(x) for x in zip(*blocks)))


def catheter_points(
    batch,
    centerline: np.ndarray,
    c: np.ndarray,
    j: np.ndarray,
    q: np.ndarray,
    w: np.ndarray,
    dtype=jnp.float32,
    chunk: int = 4096,
) -> np.ndarray:
    """(n, P, 3) float64 mm: catheter centre lines of solutions (q (n, 4), w (n, K, 2)) of
    configurations ``c`` at positions ``j`` of ``centerline`` (NaN padding), in chunks of a
    fixed size so any count reuses one program."""
    c, j = np.asarray(c, np.int64), np.asarray(j, np.int64)
    n, P = len(c), batch.sample_part.shape[1]
    out = np.full((n, P, 3), np.nan)
    cl = np.asarray(centerline, np.float64)
    B = max(1, min(chunk, n))
    a = lambda x, t=dtype: jnp.asarray(x, t)
    for lo in range(0, n, B):
        idx = np.arange(lo, min(lo + B, n))
        pad = np.concatenate([idx, np.full(B - len(idx), idx[0])])
        cc = c[pad]
        pts = _centerlines(
            a(q[pad]),
            a(cl[j[pad]]),
            a(w[pad]),
            a(batch.part_length[cc]),
            a(batch.part_actuator[cc], jnp.int32),
            a(batch.sample_part[cc], jnp.int32),
            a(batch.sample_s[cc]),
        )
        out[idx] = np.asarray(pts, np.float64)[: len(idx)]
    out[~batch.sample_mask[c]] = np.nan
    return out
