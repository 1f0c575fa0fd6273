"""A sweep in blocks of configurations: results leave memory as each block is done.

:func:`block_ranges` cuts the configurations into blocks of ``output.block_configs``;
:func:`solve_block` runs stages 3-6 of :mod:`.stages` (starts, neighbour passes, roll gauge,
eq. (10)) on one block's problems. Every block uses the sweep's one compiled program (its
problems are a subset of the sweep's padded data), and each lane's arithmetic does not depend
on the others, so a block's results are the same bits whichever blocks run with it, in this
process or another: a resumed or distributed sweep equals an uninterrupted one.

A block's results are a :class:`~jaxcath.fit.solution.Solutions` (stored dtypes); they travel
as its grids (:meth:`~jaxcath.fit.solution.Solutions.to_grids`, the ``(C, J, ...)`` layout of
:data:`~jaxcath.fit.solution.GRID_FIELDS` that ``results.zarr`` and ``trajectories.npz`` hold)
and come back from them (:meth:`~jaxcath.fit.solution.Solutions.from_grids`), with the block's
:class:`BlockRecord`. Catheter points are not kept: they are a function of the solution and the
design (:func:`catheter_points`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..catheter.mesh import pack_meshes
from ..config import SweepConfig
from ..fit.solution import STATUS_NAMES, Solutions
from ..runtime import timed
from .fitting import fit_problems
from .penetration import penetrate
from .stages import Problems, SpacePads, _centerlines, fix_roll

__all__ = [
    "BlockRecord",
    "block_ranges",
    "positions_padded",
    "solve_block",
    "catheter_points",
]


class BlockRecord(NamedTuple):
    """What a solved block reports, to the process that runs the sweep (a Dask task returns it)
    and in its marker file (:meth:`~jaxcath.output.store.ResultStore.write_block`).

    lanes : solver lanes; problems : problems; lane_status_counts : {status code (str): lanes};
    timings_s : {``fit``, ``meshes``, ``penetration``: s}; chunks : {chunk file: SHA-256, or
    None for a chunk of fill values} (the store adds them; None before). A marker an older
    jaxcath wrote may lack fields: they read as these defaults (never mutated).
    """

    lanes: int = 0
    problems: int = 0
    lane_status_counts: dict = {}
    timings_s: dict = {}
    chunks: dict | None = None

    def to_json(self) -> dict:
        """The marker file's object (no ``chunks`` key before the store adds them)."""
        return {k: v for k, v in self._asdict().items() if v is not None}

    @classmethod
    def from_json(cls, obj: dict) -> BlockRecord:
        """A marker file's object (unknown keys ignored; a damaged one, not an object, reads as
        a record without checksums, so its block is solved again)."""
        return cls(**{k: obj[k] for k in cls._fields if k in obj}) if isinstance(obj, dict) else cls()


def block_ranges(n_configs: int, block_configs: int) -> list[slice]:
    """Consecutive configuration rows of each block."""
    return [slice(lo, min(lo + block_configs, n_configs)) for lo in range(0, n_configs, block_configs)]


def solve_block(
    cfg: SweepConfig, problems: Problems, solver, scene, rows: slice, pads: SpacePads, progress=None
) -> tuple[Solutions, BlockRecord]:
    """Stages 3-6 on the problems of configurations ``rows`` (one patient's ``problems``): their
    solutions (stored dtypes) and the block's record."""
    timings: dict[str, float] = {}
    with timed(timings, "fit"):
        sub = problems.subset((problems.c >= rows.start) & (problems.c < rows.stop))
        fits = fit_problems(cfg, sub, solver, progress)
        best = fix_roll(sub, fits.best)
    with timed(timings, "meshes"):
        meshes = pack_meshes(problems.configs[rows], cfg.design.mesh_resolution_mm, n_vertices=pads.V, n_rings=pads.R)
    with timed(timings, "penetration"):
        cl, local = problems.centerlines[0], sub.c - rows.start
        pen, n_out, n_past = penetrate(
            cfg.penetration, scene, meshes, problems.batch, sub.c, cl[sub.j], best, problems.dtype, cl, mesh_index=local
        )
    record = BlockRecord(
        lanes=int(len(fits.lane_status)),
        problems=int(sub.n),
        lane_status_counts={str(k): int(np.sum(fits.lane_status == k)) for k in STATUS_NAMES},
        timings_s={k: round(v, 4) for k, v in timings.items()},
    )
    return best._replace(penetration=pen, n_outside=n_out, n_past_end=n_past).stored(), record


def positions_padded(c: np.ndarray, C: int) -> int:
    """J, the grids' position axis: the most positions any configuration has (at least 1)."""
    return max(1, int(np.bincount(np.asarray(c, np.int64), minlength=C).max())) if len(c) else 1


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
