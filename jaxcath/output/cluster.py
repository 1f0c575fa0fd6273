"""Dask: a cohort's patients, or one large sweep's blocks, as tasks on a cluster.

``--cluster local:N`` starts a ``LocalCluster`` of N worker processes here; ``--cluster
tcp://HOST:PORT`` uses a running Dask scheduler (dask-jobqueue on SLURM or PBS, dask-ssh, ...),
whose workers must see the run folder's file system. Each worker process sets up the runtime
once (XLA's flags, the persistent compile cache: :func:`worker_setup`) and keeps what a sweep's
blocks share (problems, the compiled solver, the ray-casting scene) between its tasks.

A block task writes its arrays into the run's ``results.zarr`` (each block owns whole chunks)
and then its marker, exactly as a block solved in the driving process; a task retried after a
lost worker finds the marker, if its first try got that far, and writes nothing twice; one
that died before rewrites the block's own chunks with the same bits. Every block's results are the same bits
in any process (one compiled program, no lane depends on another), so a distributed sweep's
folder equals a serial one's.
"""

from __future__ import annotations

import hashlib
import threading
from pathlib import Path

from ..errors import JaxcathError

__all__ = ["client_for", "worker_setup", "block_runner", "solve_block_task"]

#: Per worker process: the last sweep's shared state, by its whole configuration, anatomy and
#: folder (one entry, so a worker that moves on to another sweep frees the previous one's
#: arrays and scene), and the lock that makes a worker with several threads build it once and
#: run its block tasks one at a time (each already keeps the cores busy with its own threads).
_CONTEXT: dict = {}
_LOCK = threading.Lock()
#: What :func:`worker_setup` has done in this process (it runs once per process and dtype).
_SET_UP: set = set()


def client_for(spec: str):
    """A Dask client for ``--cluster``, and the LocalCluster it started (or None): ``local:N``
    (N worker processes, one thread each) or ``tcp://HOST:PORT`` (a running scheduler)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise JaxcathError(
            "--cluster needs Dask's distributed scheduler: pip install 'jaxcath[cluster]' (dask and distributed)"
        ) from None
    if spec.startswith("local:"):
        try:
            n = int(spec[len("local:") :])
        except ValueError:
            n = 0
        if not 1 <= n <= 256:
            raise JaxcathError(f"--cluster {spec}: local:N needs a worker count N from 1 to 256 (local:2)")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    if spec.startswith(("tcp://", "tls://")):
        try:
            return Client(spec, timeout="30s"), None
        except (OSError, TimeoutError) as exc:
            raise JaxcathError(
                f"--cluster {spec}: cannot reach the Dask scheduler ({exc}); check the address and "
                "that the scheduler runs"
            ) from None
    raise JaxcathError(
        f"--cluster {spec!r}: give local:N (N worker processes here) or tcp://HOST:PORT (a Dask scheduler)"
    )


def worker_setup(cfg) -> None:
    """In a fresh worker process, what the CLI does first: XLA's flags, the compile cache and,
    for ``fit.dtype=float64``, JAX's 64-bit mode (idempotent)."""
    if cfg.fit.dtype in _SET_UP:
        return
    from .. import runtime

    runtime.setup(cache=True)
    if cfg.fit.needs_x64:
        import jax

        jax.config.update("jax_enable_x64", True)
    _SET_UP.add(cfg.fit.dtype)


def _token(cfg, folder: Path) -> str:
    """A short hash of the whole configuration (``output`` included: the block size decides the
    rows) and the run folder: what a worker's cached state and a task's key must match."""
    from ..config import to_toml

    return hashlib.sha256((to_toml(cfg) + "\0" + str(folder)).encode()).hexdigest()[:16]


def _context(cfg, aorta, folder: Path):
    """This worker's plan, scene and store for the sweep of ``cfg`` on ``aorta`` into ``folder``
    (call with :data:`_LOCK` held)."""
    from ..study.sweep import plan_sweep
    from .staging import RESUME_DIR
    from .store import open_store, sweep_fingerprint

    key = (sweep_fingerprint(cfg, aorta), _token(cfg, folder))
    if key not in _CONTEXT:
        _CONTEXT.clear()
        if not (folder / RESUME_DIR / "state.json").is_file():
            # the driver made the store: a worker that cannot see it is on another file system
            raise JaxcathError(
                f"--cluster: the run folder {folder} is not visible from this Dask worker; put "
                "output.root on a file system every worker sees (an absolute path)"
            )
        plan = plan_sweep(cfg, aorta, allow_short=True)
        plan.solver.compile()
        sink = open_store(folder, cfg)(
            aorta, list(plan.problems.batch.names), plan.J, cfg.design.max_actuators, cfg.output.block_configs
        )
        _CONTEXT[key] = (plan, aorta.scene(), sink)
    return _CONTEXT[key]


def solve_block_task(cfg, aorta, folder: str, k: int) -> dict:
    """A Dask task: block ``k`` of the sweep of ``cfg`` on ``aorta``, solved and written into the
    run folder ``folder`` (its ``results.zarr``, then its marker), unless its marker is there
    already (a retried task whose first try finished). Returns the block's record."""
    from ..study.sweep import solve_stored_block

    worker_setup(cfg)
    with _LOCK:
        plan, scene, sink = _context(cfg, aorta, Path(folder))
        record = sink.done(k)
        if record is None:
            _, record = solve_stored_block(cfg, plan, scene, aorta, k, sink)
    return record


def block_runner(client, cfg, aorta, folder, log=print):
    """The ``remote`` argument of :func:`~jaxcath.study.sweep.run_sweep`: its blocks as Dask
    tasks on ``client`` (the anatomy sent once to every worker), writing into the staging run
    folder ``folder``; returns when every block is written, raising a task's error as the
    serial sweep would. It returns each block's record, so the driver does not depend on
    seeing the workers' marker files at once (a network file system may cache their absence)."""
    where = Path(folder).resolve()  # a worker elsewhere resolves a relative path against its own directory

    def run(todo: list[int], progress=None) -> dict[int, dict]:
        from distributed import as_completed

        from .store import sweep_fingerprint

        token = sweep_fingerprint(cfg, aorta)[:12] + "-" + _token(cfg, where)  # one run's tasks only
        workers = len(client.scheduler_info()["workers"])
        log(f"sweep: {len(todo)} blocks as tasks on {workers} Dask workers")
        shared = client.scatter(aorta, broadcast=True)
        futs = {
            client.submit(
                solve_block_task, cfg, shared, str(where), k, key=f"jaxcath-block-{k}-{token}", retries=2, pure=False
            ): k
            for k in todo
        }
        records = {}
        for fut in as_completed(futs):
            records[futs[fut]] = record = fut.result()  # a task's error is raised here
            if progress is not None:
                progress.update(record["lanes"])
        return records

    return run
