"""Dask: a cohort's patients, or one large sweep's blocks, as tasks on a cluster.

``--cluster local:N`` starts a ``LocalCluster`` of N worker processes here; ``--cluster
tcp://HOST:PORT`` uses a running Dask scheduler (dask-jobqueue on SLURM or PBS, dask-ssh, ...),
whose workers must see the run folder's file system. Each worker process sets up the runtime
once (XLA's flags, the persistent compile cache: :func:`worker_setup`) and keeps what a sweep's
blocks share (problems, the compiled solver, the ray-casting scene) between its tasks.

A block task writes its arrays into the run's ``results.zarr`` (each block owns whole chunks)
and then its marker, exactly as a block solved in the driving process; a task retried after a
lost worker finds the marker and writes nothing twice. Every block's results are the same bits
in any process (one compiled program, no lane depends on another), so a distributed sweep's
folder equals a serial one's.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import JaxcathError

__all__ = ["client_for", "worker_setup", "block_runner", "solve_block_task"]

#: Per worker process: the last sweep's shared state, by its fingerprint (one entry, so a
#: worker that moves on to another sweep frees the previous one's arrays and scene).
_CONTEXT: dict = {}


def client_for(spec: str):
    """A Dask client for ``--cluster``, and the LocalCluster it started (or None): ``local:N``
    (N worker processes, one thread each) or ``tcp://HOST:PORT`` (a running scheduler)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise JaxcathError("--cluster needs Dask's distributed scheduler: pip install 'jaxcath[cluster]' (dask and "
                           "distributed)") from None
    if spec.startswith("local:"):
        try:
            n = int(spec[len("local:"):])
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
            raise JaxcathError(f"--cluster {spec}: cannot reach the Dask scheduler ({exc}); check the address and "
                               "that the scheduler runs") from None
    raise JaxcathError(f"--cluster {spec!r}: give local:N (N worker processes here) or tcp://HOST:PORT (a Dask "
                       "scheduler)")


def worker_setup(cfg) -> None:
    """In a fresh worker process, what the CLI does first: XLA's flags, the compile cache and,
    for ``fit.dtype=float64``, JAX's 64-bit mode (idempotent)."""
    from .. import runtime

    runtime.setup(cache=True)
    if cfg.fit.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)


def _context(cfg, aorta, folder: Path):
    """This worker's plan, scene and store for the sweep of ``cfg`` on ``aorta`` into ``folder``."""
    from ..meshes.scene import AortaScene
    from ..study.sweep import plan_sweep
    from .store import open_store, sweep_fingerprint

    key = (sweep_fingerprint(cfg, aorta), str(folder))
    if key not in _CONTEXT:
        _CONTEXT.clear()
        plan = plan_sweep(cfg, aorta, allow_short=True)
        plan.solver.compile()
        sink = open_store(folder, cfg)(aorta, list(plan.problems.batch.names), plan.J, cfg.design.max_actuators,
                                       cfg.output.block_configs)
        _CONTEXT[key] = (plan, AortaScene(aorta.vertices, aorta.faces), sink)
    return _CONTEXT[key]


def solve_block_task(cfg, aorta, folder: str, k: int) -> dict:
    """A Dask task: block ``k`` of the sweep of ``cfg`` on ``aorta``, solved and written into the
    run folder ``folder`` (its ``results.zarr`` and marker), unless it is there already (a
    retried task). Returns the block's record."""
    from ..study.sweep import solve_stored_block

    worker_setup(cfg)
    plan, scene, sink = _context(cfg, aorta, Path(folder))
    record = sink.done(k)
    if record is None:
        _, record = solve_stored_block(cfg, plan, scene, aorta, k, sink)
    return record


def block_runner(client, cfg, aorta, folder, log=print):
    """The ``remote`` argument of :func:`~jaxcath.study.sweep.run_sweep`: its blocks as Dask
    tasks on ``client`` (the anatomy sent once to every worker), writing into the staging run
    folder ``folder``; returns when every block is written, raising a task's error as the
    serial sweep would."""
    def run(todo: list[int], progress=None) -> None:
        from distributed import as_completed

        from .store import sweep_fingerprint

        fp = sweep_fingerprint(cfg, aorta)[:12]
        workers = len(client.scheduler_info()["workers"])
        log(f"sweep: {len(todo)} blocks as tasks on {workers} Dask workers")
        shared = client.scatter(aorta, broadcast=True)
        futs = [client.submit(solve_block_task, cfg, shared, str(folder), k, key=f"jaxcath-block-{k}-{fp}",
                              retries=2, pure=False) for k in todo]
        for fut in as_completed(futs):
            record = fut.result()  # a task's error is raised here
            if progress is not None:
                progress.update(record["lanes"])
    return run
