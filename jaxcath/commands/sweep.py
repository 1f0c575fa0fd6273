"""``jaxcath sweep``: the design study on one anatomy, streamed block by block into its run folder
(:func:`~jaxcath.output.rundir.write_run`); with ``--cluster``, its blocks as tasks on a Dask
cluster (:func:`block_runner`).

A block task writes its arrays into the run's ``results.zarr`` (each block owns whole chunks)
and then its marker, exactly as a block solved in the driving process; a task retried after a
lost worker finds the marker, if its first try got that far, and writes nothing twice; one that
died before rewrites the block's own chunks with the same bits. Every block's results are the
same bits in any process (one compiled program, no lane depends on another), so a distributed
sweep's folder equals a serial one's. Each worker process keeps what a sweep's blocks share
(problems, the compiled solver, the ray-casting scene) between its tasks.
"""

from __future__ import annotations

import argparse
import hashlib
import threading
import time
from pathlib import Path

from .. import runtime
from ..anatomy.load import load_estimate
from ..config import to_toml
from ..errors import JaxcathError
from ..execute import DaskExecutor, Executor
from ..output.rundir import write_run
from ..output.staging import RESUME_DIR, claim_run_folder
from ..output.store import open_store, sweep_fingerprint
from ..study import sweep  # load_aorta, run_sweep through the module: tests replace them
from .common import config_arguments, keep_note, load, trust

__all__ = ["add_parser", "run", "block_runner", "solve_block_task"]

#: Per worker process: the last sweep's shared state, by its whole configuration, anatomy and
#: folder (one entry, so a worker that moves on to another sweep frees the previous one's
#: arrays and scene), and the lock that makes a worker with several threads build it once and
#: run its block tasks one at a time (each already keeps the cores busy with its own threads).
_CONTEXT: dict = {}
_LOCK = threading.Lock()


def add_parser(sub) -> None:
    sw = sub.add_parser("sweep", help="run the design study and write a run folder under outputs/")
    config_arguments(sw, "design.max_actuators=1")
    sw.add_argument(
        "--cluster",
        default="",
        metavar="local:N|tcp://HOST:PORT",
        help="solve the sweep's blocks (output.block_configs configurations each) as Dask tasks: local:N "
        "starts N worker processes here, tcp://HOST:PORT uses a running Dask scheduler (output.root "
        "must then be on a file system every worker sees)",
    )
    sw.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load(args)
    runtime.enable_cache()
    # claimed before the work: a clash with another run, or an unwritable output.root, is
    # found now rather than after the sweep; an interrupted run of the same id is resumed
    folder = claim_run_folder(cfg.output.root, cfg.output.run_id, resumable=True)
    with keep_note(folder), folder:
        if folder.resumed:
            print(f"resuming run {folder.run_id} from its finished blocks")
        t0 = time.perf_counter()
        if (line := load_estimate(cfg.aorta.mesh)) is not None:
            print(line)  # a large mesh's wait announced before it starts
        aorta = sweep.load_aorta(cfg)
        for line in aorta.notes:
            print(f"aorta: {line}")
        t_aorta = time.perf_counter() - t0
        store = open_store(folder.staging, cfg)
        # prints the size first; refuses one too large; streams each block into the staging folder
        if args.cluster:
            with DaskExecutor(args.cluster, cfg.fit.needs_x64).start() as executor:
                remote = block_runner(executor, cfg, aorta, folder.staging)
                result = sweep.run_sweep(cfg, aorta, log=print, store=store, remote=remote)
        else:
            result = sweep.run_sweep(cfg, aorta, log=print, store=store)
        result = result.with_load_time(t_aorta)  # loading, repair and centre-line extraction
        path = write_run(result, figures=cfg.output.figures, folder=folder, command=args.command_line)
    print(f"run folder: {path}")
    if result.resumed_blocks:
        print(f"resumed: {result.resumed_blocks} of {result.blocks} blocks read back, not recomputed")
    print_summary(result)
    return trust([result])


def print_summary(result) -> None:
    """The sweep's sizes and timings, its problems' status counts and its top 10, on stdout."""
    s = result.scores
    order = s.order
    fmt_rank = lambda i: f"{s.rank[i]:>4}" if s.ranked[i] else "   -"
    print(
        f"{result.batch.n_configs} configurations, {result.n_problems} problems, "
        f"{result.n_lanes} solver lanes; fit {result.timings_s['fit']:.1f} s "
        f"(compile {result.timings_s['compile']:.1f} s), penetration {result.timings_s['penetration']:.1f} s, "
        f"total {result.timings_s['total']:.1f} s"
    )
    print(f"problem status: {result.status_causes().describe(result.status)}")
    n_past = int((result.n_past_end > 0).sum())
    if n_past:  # said, so a designer knows why these vertices are not in d_p
        print(
            f"{n_past} problems have catheter vertices past a vessel end (a cap or cut "
            "face, not wall): left out of eq. (10), counted in results.zarr's n_past_end"
        )
    print(f"{'rank':>4}  {'name':<14} {'d_p':>9} {'theta':>7} {'score':>7}")
    for i in order[: min(10, len(order))]:
        print(f"{fmt_rank(i)}  {result.batch.names[i]:<14} {s.d_p[i]:9.3f} {s.theta[i]:7.3f} {s.score[i]:7.4f}")


def _token(cfg, folder: Path) -> str:
    """A short hash of the whole configuration (``output`` included: the block size decides the
    rows) and the run folder: what a worker's cached state and a task's key must match."""
    return hashlib.sha256((to_toml(cfg) + "\0" + str(folder)).encode()).hexdigest()[:16]


def _context(cfg, aorta, folder: Path):
    """This worker's plan, scene and store for the sweep of ``cfg`` on ``aorta`` into ``folder``
    (call with :data:`_LOCK` held)."""
    key = (sweep_fingerprint(cfg, aorta), _token(cfg, folder))
    if key not in _CONTEXT:
        _CONTEXT.clear()
        if not (folder / RESUME_DIR / "state.json").is_file():
            # the driver made the store: a worker that cannot see it is on another file system
            raise JaxcathError(
                f"--cluster: the run folder {folder} is not visible from this Dask worker; put "
                "output.root on a file system every worker sees (an absolute path)"
            )
        plan = sweep.plan_sweep(cfg, aorta, allow_short=True)
        plan.solver.compile()
        sink = open_store(folder, cfg)(
            aorta, list(plan.problems.batch.names), plan.J, cfg.design.max_actuators, cfg.output.block_configs
        )
        _CONTEXT[key] = (plan, aorta.scene(), sink)
    return _CONTEXT[key]


def solve_block_task(cfg, aorta, folder: str, k: int):
    """A task: block ``k`` of the sweep of ``cfg`` on ``aorta``, solved and written into the
    run folder ``folder`` (its ``results.zarr``, then its marker), unless its marker is there
    already (a retried task whose first try finished). Returns the block's record."""
    with _LOCK:
        plan, scene, sink = _context(cfg, aorta, Path(folder))
        record = sink.done(k)
        if record is None:
            _, record = sweep.solve_stored_block(cfg, plan, scene, aorta, k, sink)
    return record


def block_runner(executor: Executor, cfg, aorta, folder, log=print):
    """The ``remote`` argument of :func:`~jaxcath.study.sweep.run_sweep`: its blocks as tasks on
    ``executor`` (the anatomy sent once to every worker), writing into the staging run folder
    ``folder``; returns when every block is written, raising a task's error as the serial sweep
    would. It returns each block's record, so the driver does not depend on seeing the workers'
    marker files at once (a network file system may cache their absence)."""
    where = Path(folder).resolve()  # a worker elsewhere resolves a relative path against its own directory

    def run(todo: list[int], progress=None) -> dict:
        token = sweep_fingerprint(cfg, aorta)[:12] + "-" + _token(cfg, where)  # one run's tasks only
        log(f"sweep: {len(todo)} blocks as tasks on {executor.workers} {'Dask ' if executor.remote else ''}workers")
        shared = executor.share(aorta)
        futs = {
            executor.submit(
                solve_block_task, cfg, shared, str(where), k, key=f"jaxcath-block-{k}-{token}", retries=2
            ): k
            for k in todo
        }
        records = {}
        for fut in executor.as_completed(futs):
            records[futs[fut]] = record = fut.result()  # a task's error is raised here
            if progress is not None:
                progress.update(record.lanes)
        return records

    return run
