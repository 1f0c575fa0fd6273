"""Where work runs: one small :class:`Executor` protocol, here (serially or in threads) or on a
Dask cluster (:class:`~jaxcath.execute.dask.DaskExecutor`).

A cohort's patients (``jaxcath cohort``) and one large sweep's blocks (``jaxcath sweep
--cluster``) are submitted as tasks to an executor and collected as they finish; the work
itself does not know where it runs. A task's future has ``result()``, which returns its value
or raises its error, as :class:`concurrent.futures.Future` and Dask's futures do.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

from .dask import DaskExecutor

__all__ = ["Executor", "SerialExecutor", "ThreadExecutor", "executor_for"]


class Executor(Protocol):
    """Tasks submitted, then collected as they finish.

    ``name``: what the run records (``"serial"``, ``"threads"``, the ``--cluster`` spec);
    ``remote``: the tasks run in other processes, which share the run folder's file system,
    not this process's memory; ``workers``: how many run at once.
    """

    name: str
    remote: bool

    @property
    def workers(self) -> int: ...

    def submit(self, fn: Callable, *args, key: str = "", retries: int = 0) -> Any:
        """``fn(*args)`` as a task; returns its future. ``key`` names it (a cluster's task
        key), ``retries``: how often it is re-run after a lost worker."""
        ...

    def as_completed(self, futures: Iterable) -> Iterator:
        """The futures in the order they finish."""
        ...

    def share(self, obj: Any) -> Any:
        """``obj`` as the tasks' argument (sent once to every worker on a cluster)."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc) -> None: ...


class _Deferred:
    """A serial task's future: run when its result is first asked for, in this thread."""

    def __init__(self, fn: Callable, args: tuple):
        self._fn, self._args, self._done, self._value, self._error = fn, args, False, None, None

    def result(self):
        if not self._done:
            self._done = True
            fn, args = self._fn, self._args
            assert fn is not None and args is not None  # held until the task has run
            try:
                self._value = fn(*args)
            except BaseException as exc:  # raised again below, and to every later caller
                self._error = exc
            self._fn = self._args = None
        if self._error is not None:
            raise self._error
        return self._value


class SerialExecutor:
    """Every task in this process, one after the other, in the order submitted: each runs
    when :meth:`as_completed` reaches it, so an error (``cohort.on_error=stop``) ends the rest
    before they start, as a plain loop would."""

    name = "serial"
    remote = False
    workers = 1

    def submit(self, fn: Callable, *args, key: str = "", retries: int = 0) -> _Deferred:
        return _Deferred(fn, args)

    def as_completed(self, futures: Iterable) -> Iterator:
        return iter(list(futures))

    def share(self, obj: Any) -> Any:
        return obj

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ThreadExecutor:
    """Tasks on ``workers`` threads of this process (a cohort writes each patient's folder in
    one while the next patient is solved); closing waits for the running tasks."""

    name = "threads"
    remote = False

    def __init__(self, workers: int = 1, thread_name_prefix: str = "jaxcath"):
        self.workers = int(workers)
        self._pool = concurrent.futures.ThreadPoolExecutor(self.workers, thread_name_prefix=thread_name_prefix)

    def submit(self, fn: Callable, *args, key: str = "", retries: int = 0) -> concurrent.futures.Future:
        return self._pool.submit(fn, *args)

    def as_completed(self, futures: Iterable) -> Iterator:
        return concurrent.futures.as_completed(futures)

    def share(self, obj: Any) -> Any:
        return obj

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def __enter__(self) -> ThreadExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def executor_for(cluster: str = "", x64: bool = False) -> Executor:
    """The executor of a ``--cluster`` option: empty is :class:`SerialExecutor` (this process),
    ``local:N`` or ``tcp://HOST:PORT`` a :class:`~jaxcath.execute.dask.DaskExecutor` whose
    workers turn on JAX's 64-bit mode with ``x64`` (``fit.dtype=float64``)."""
    return DaskExecutor(cluster, x64) if cluster else SerialExecutor()
