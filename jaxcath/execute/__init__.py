"""Where work runs: the :class:`Executor` protocol, serially, in threads or on a Dask cluster.

Imports only ``errors`` and ``runtime`` of jaxcath (and Dask lazily, an optional dependency).
"""

from .dask import DaskExecutor, client_for, worker_setup
from .executor import Executor, SerialExecutor, ThreadExecutor, executor_for

__all__ = [
    "Executor",
    "SerialExecutor",
    "ThreadExecutor",
    "DaskExecutor",
    "executor_for",
    "client_for",
    "worker_setup",
]
