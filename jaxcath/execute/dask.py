"""Dask: tasks on a cluster, for ``--cluster`` (a cohort's patients, one large sweep's blocks).

``--cluster local:N`` starts a ``LocalCluster`` of N worker processes here; ``--cluster
tcp://HOST:PORT`` uses a running Dask scheduler (dask-jobqueue on SLURM or PBS, dask-ssh, ...),
whose workers must see the run folder's file system. :class:`DaskExecutor` is the one place
that starts the client (:func:`client_for`), sets up each worker process before its first task
(XLA's flags, the persistent compile cache and, for ``fit.dtype=float64``, JAX's 64-bit mode:
:func:`worker_setup`) and shuts the client and its LocalCluster down.

``dask`` and ``distributed`` are an optional dependency (``pip install 'jaxcath[cluster]'``):
they are imported only when a cluster is started or its futures are awaited.
"""

from __future__ import annotations

import jax

from .. import runtime
from ..errors import JaxcathError

__all__ = ["client_for", "worker_setup", "DaskExecutor"]

#: What :func:`worker_setup` has done in this process (it runs once per process and dtype).
_SET_UP: set = set()


def client_for(spec: str):
    """A Dask client for ``--cluster``, and the LocalCluster it started (or None): ``local:N``
    (N worker processes, one thread each) or ``tcp://HOST:PORT`` (a running scheduler)."""
    try:
        from distributed import Client, LocalCluster  # optional and heavy: only for --cluster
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
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,  # pyright: ignore[reportArgumentType]  (None: no dashboard, as documented; annotated str)
        )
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


def worker_setup(x64: bool = False) -> None:
    """In a fresh worker process, what the CLI does first: XLA's flags, the compile cache and,
    with ``x64`` (``fit.dtype=float64``), JAX's 64-bit mode (idempotent)."""
    if x64 in _SET_UP:
        return
    runtime.setup(cache=True)
    if x64:
        jax.config.update("jax_enable_x64", True)
    _SET_UP.add(x64)


def _set_up_then(x64: bool, fn, *args):
    """A task as it runs on a worker: the worker's set-up (once per process), then ``fn(*args)``."""
    worker_setup(x64)
    return fn(*args)


class DaskExecutor:
    """:class:`~jaxcath.execute.executor.Executor` on a Dask cluster (``--cluster SPEC``).

    The client is started on first use (or by :meth:`start`), so a resumed cohort with nothing
    left to do starts no cluster. Every task runs after :func:`worker_setup` in its worker
    process; ``key`` names a task (one run's tasks only) and ``retries`` re-runs it after a lost
    worker (each task must then be safe to run twice).
    """

    remote = True

    def __init__(self, spec: str, x64: bool = False):
        self.name = spec
        self._x64 = bool(x64)
        self._client = self._local = None

    def start(self) -> DaskExecutor:
        """Start the client (and a LocalCluster for ``local:N``) now: a bad spec or an
        unreachable scheduler is one line before any work."""
        if self._client is None:
            self._client, self._local = client_for(self.name)
        return self

    @property
    def client(self):
        """The Dask client, started on first use."""
        client = self.start()._client
        assert client is not None  # start() set it
        return client

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info()["workers"])

    def submit(self, fn, *args, key: str = "", retries: int = 0):
        return self.client.submit(
            _set_up_then, self._x64, fn, *args, key=key or None, retries=retries or None, pure=False
        )

    def as_completed(self, futures):
        from distributed import as_completed  # optional and heavy: only for --cluster

        return as_completed(futures)

    def share(self, obj):
        """``obj`` sent once to every worker (a large anatomy), for the tasks' arguments."""
        return self.client.scatter(obj, broadcast=True)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            if self._local is not None:
                self._local.close()
            self._client = self._local = None

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
