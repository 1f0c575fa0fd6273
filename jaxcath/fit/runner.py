"""The host runner: one compiled chunk program, called from host threads over any number of lanes.

:class:`LaneSolver` compiles :func:`~jaxcath.fit.lanes.solve_lanes` for one chunk of lanes
(fixed shapes, so the whole sweep is one program, reused by any later sweep of the same padded
shapes), pads the last chunk, and feeds chunks to the program from several threads.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from jax.stages import Compiled

from .lanes import solve_lanes
from .problem import SweepData, gather_lanes
from .solution import FitOptions, LaneResult

__all__ = ["LaneSolver", "default_workers", "solver_compiler_options"]


def solve_chunk(
    data: SweepData,
    c,
    j,
    q0,
    w0,
    opts: FitOptions,
    T: int,
    iterations,
    rounds,
    P: int | None = None,
    polish=None,
    lam0=None,
) -> LaneResult:
    """Lanes (B,) of problems from initial guesses q0 (B, 4), w0 (B, K, 2) (and eq. (6)'s
    multipliers lam0 (B,), default 0): the lane-minor kernel
    (:func:`~jaxcath.fit.lanes.solve_lanes`), equal to ``vmap`` of
    :func:`~jaxcath.fit.reference.solve_problem` (tested) and about 3x faster on the CPU.
    ``T`` window points and ``P`` catheter samples (static; default all of ``data``'s);
    ``polish`` point-to-point steps (traced; default ``opts.polish_iterations``)."""
    lanes = gather_lanes(data, c, j, T, P)
    return solve_lanes(lanes, q0.T, jnp.moveaxis(w0, 0, -1), opts, iterations, rounds, polish, lam0)


def chunk_program(opts: FitOptions, T: int, P: int | None = None):
    """The jitted chunk solver: one single-device program.

    Not split across devices with ``shard_map``: XLA compiles an SPMD-partitioned program
    differently from a single-device one (other fusions, other float32 rounding), so results
    then depended on the device count (1 device against 2 or 4 moved a score by 6e-4 and could
    swap close ranks). :class:`LaneSolver` runs this one program from several host threads
    instead, so every lane gets bitwise the same result on any machine with the same build.
    """
    fn = lambda data, c, j, q0, w0, n, m, k, lam0: solve_chunk(data, c, j, q0, w0, opts, T, n, m, P, k, lam0)
    return jax.jit(fn, compiler_options=solver_compiler_options())


def solver_compiler_options() -> dict:
    """XLA options for the solver's programs: on the CPU, no YNNPACK fusions.

    XLA:CPU's YNNPACK reduction fusion (on by default in jaxlib 0.10) miscompiles the
    lane-minor chain in float32: two fused reductions feeding one sum came out wrong by
    hundreds of mm. ``tests/test_pipeline.py`` found it: its sweep runs in a process where
    JAX started with XLA's default flags. The CLI also turns the reduce fusion off
    process-wide, but a library user may have started JAX first, so the solver's own programs
    say it.
    """
    return {"xla_cpu_experimental_ynn_fusion_type": ""} if jax.default_backend() == "cpu" else {}


#: Compiled chunk programs by (options, window, argument shapes): a new sweep with the same
#: padded shapes (other configurations, another aorta of the same size) reuses its program.
#: Per process, like ``jax.jit``'s own cache (the persistent cache keeps them across processes).
_COMPILED: dict[tuple, Compiled] = {}


def default_workers() -> int:
    """Host threads that feed the solver: two per core this process may use, at most 16.

    Two per core, because each call also has host work (padding, transfers) that holds the GIL:
    while one thread's chunk runs in XLA, another prepares its own. Measured on 2 cores: 2
    threads were slower than 3, 4 or 6, which tied (``benchmarks/README.md``)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(2, min(2 * n, 16))


class LaneSolver:
    """Solves any number of lanes in fixed-size chunks with one compiled program per size class.

    ``workers`` host threads each take the next chunk and run the compiled program on it; XLA
    runs the calls concurrently, and as each lane's arithmetic does not depend
    on the others in its chunk, the result is bitwise the same for any number of workers,
    chunk size or device count (tested).

    Parameters
    ----------
    data : SweepData
    opts : FitOptions
    T : int
        Aorta window size (static).
    chunk : int
        Lanes per compiled call; the last chunk of each class is padded.
    n_actuators : int
    workers : int, optional
        Host threads (default :func:`default_workers`).
    classes : sequence of (P, T) int pairs, optional
        Size classes: catheter samples and window points of each class's program (default one
        class, all of ``data``'s samples and ``T``).
    config_class : (C,) int array, optional
        Each configuration row's class (default 0). A lane runs in its configuration's class;
        the classes are fixed by the design space, so a lane gets the same bits in any sweep.
    needed : sequence of int, optional
        The classes :meth:`compile` compiles up front (default all); others compile on first use.
    """

    def __init__(
        self,
        data: SweepData,
        opts: FitOptions,
        T: int,
        chunk: int,
        n_actuators: int,
        workers: int | None = None,
        classes=None,
        config_class=None,
        needed=None,
    ):
        self.data, self.opts, self.T, self.chunk, self.K = data, opts, T, chunk, n_actuators
        self.workers = default_workers() if workers is None else max(1, int(workers))
        self.dtype = data.aorta.dtype
        self.classes = tuple((int(p), int(t)) for p, t in (classes or [(data.sample_s.shape[1], T)]))
        C = data.sample_s.shape[0]
        self.config_class = np.zeros(C, np.int32) if config_class is None else np.asarray(config_class, np.int32)
        self.needed = tuple(range(len(self.classes))) if needed is None else tuple(int(b) for b in needed)
        self._compiled: dict[int, Compiled] = {}
        self.compile_s = 0.0

    def _args(self, c, j, q0, w0, iterations, rounds, polish, lam0):
        return (
            self.data,
            jnp.asarray(c, jnp.int32),
            jnp.asarray(j, jnp.int32),
            jnp.asarray(q0, self.dtype),
            jnp.asarray(w0, self.dtype),
            jnp.asarray(iterations, jnp.int32),
            jnp.asarray(rounds, jnp.int32),
            jnp.asarray(polish, jnp.int32),
            jnp.asarray(lam0, self.dtype),
        )

    def _program(self, b: int) -> Compiled:
        """Class ``b``'s compiled chunk program (compiled, or reused from one of the same shapes)."""
        if b not in self._compiled:
            B, K = self.chunk, self.K
            P, T = self.classes[b]
            full = P >= self.data.sample_s.shape[1]
            args = self._args(
                np.zeros(B), np.zeros(B), np.tile([1.0, 0, 0, 0], (B, 1)), np.zeros((B, K, 2)), 1, 1, 0, np.zeros(B)
            )
            key = (
                self.opts,
                T,
                None if full else P,
                str(jax.devices()[0].platform),
                tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves(args)),
            )
            if key not in _COMPILED:
                _COMPILED[key] = chunk_program(self.opts, T, None if full else P).lower(*args).compile()
            self._compiled[b] = _COMPILED[key]
        return self._compiled[b]

    def compile(self) -> float:
        """Compile the needed classes' programs (or reuse ones of the same shapes); returns the
        seconds it took (0 when reused)."""
        t0 = time.perf_counter()
        missing = [b for b in self.needed if b not in self._compiled]
        for b in missing:
            self._program(b)
        if missing:
            self.compile_s = time.perf_counter() - t0
        return self.compile_s

    def solve(
        self,
        c: np.ndarray,
        j: np.ndarray,
        q0: np.ndarray,
        w0: np.ndarray,
        iterations: int,
        rounds: int,
        progress=None,
        polish: int | None = None,
        lam0: np.ndarray | None = None,
    ) -> LaneResult:
        """Solve lanes (N,) from initial guesses q0 (N, 4), w0 (N, K, 2) with ``iterations`` LM
        steps in each of ``rounds`` augmented-Lagrangian rounds, then ``polish`` point-to-point
        steps (default ``opts.polish_iterations``), from eq. (6)'s multipliers ``lam0`` (N,)
        (default 0). The counts are traced: every count runs the same compiled program.
        Returns a :class:`LaneResult` of numpy arrays, lane axis first; ``progress`` (a tqdm
        bar) is advanced by the lanes done."""
        self.compile()
        N = len(c)
        B = self.chunk
        polish = self.opts.polish_iterations if polish is None else int(polish)
        lam0 = np.zeros(N) if lam0 is None else np.asarray(lam0)
        if N == 0:
            K = self.K
            return LaneResult(
                np.zeros((0, 4)),
                np.zeros((0, K, 2)),
                np.zeros(0),
                np.zeros(0),
                np.zeros(0),
                np.zeros(0, np.int32),
                np.zeros(0, np.int32),
                np.zeros(0),
            )
        cls = self.config_class[np.asarray(c, np.int64)]
        # chunks of each class's lanes, in lane order within a class
        tasks = []
        for b in np.unique(cls):
            idx = np.nonzero(cls == b)[0]
            tasks += [(int(b), idx[k : k + B]) for k in range(0, len(idx), B)]
        for b in {b for b, _ in tasks}:  # compiled here, not by two threads at once
            self._program(b)
        outs: list = [None] * len(tasks)
        lock = threading.Lock()

        def run(k: int) -> None:
            b, sl = tasks[k]
            n = len(sl)
            rows = np.concatenate([sl, np.repeat(sl[:1], B - n)]) if n < B else sl
            args = self._args(c[rows], j[rows], q0[rows], w0[rows], iterations, rounds, polish, lam0[rows])
            res = self._program(b)(*args)
            outs[k] = [np.asarray(x)[:n] for x in res]
            if progress is not None:
                with lock:
                    progress.update(n)

        workers = min(self.workers, len(tasks))
        if workers == 1:
            for k in range(len(tasks)):
                run(k)
        else:
            pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxcath-solve")
            try:
                for f in [pool.submit(run, k) for k in range(len(tasks))]:
                    f.result()
            finally:  # on Ctrl-C or SIGTERM: drop the queued chunks, wait only for the running ones
                pool.shutdown(wait=True, cancel_futures=True)
        order = np.concatenate([sl for _, sl in tasks])
        fields = []
        for f in range(len(LaneResult._fields)):
            x = np.concatenate([o[f] for o in outs])
            out = np.empty_like(x)
            out[order] = x
            fields.append(out)
        return LaneResult(*fields)
