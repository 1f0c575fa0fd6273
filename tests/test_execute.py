"""The executors (jaxcath.execute): serial tasks run in order when collected, threads collect
as they finish, and a --cluster spec picks Dask without starting it."""

from __future__ import annotations

import pytest

from jaxcath.errors import JaxcathError
from jaxcath.execute import DaskExecutor, SerialExecutor, ThreadExecutor, executor_for


def test_serial_tasks_run_in_order_when_collected_and_an_error_stops_the_rest():
    ran = []

    def task(i):
        ran.append(i)
        if i == 1:
            raise ValueError("one")
        return 10 * i

    with SerialExecutor() as ex:
        futs = {ex.submit(task, i, key=f"k{i}"): i for i in range(3)}
        assert ran == []  # nothing runs before it is collected, as in a plain loop
        out = []
        with pytest.raises(ValueError, match="one"):
            for fut in ex.as_completed(futs):
                out.append(fut.result())
    assert out == [0] and ran == [0, 1]  # the third never started
    assert ex.share(ran) is ran and ex.workers == 1 and not ex.remote and ex.name == "serial"


def test_thread_tasks_collect_as_they_finish():
    with ThreadExecutor(2, thread_name_prefix="t") as ex:
        futs = {ex.submit(pow, 2, i): i for i in range(5)}
        assert sorted(f.result() for f in ex.as_completed(futs)) == [1, 2, 4, 8, 16]
    assert ex.workers == 2 and not ex.remote


def test_each_executor_has_the_protocol():
    for ex in (SerialExecutor(), ThreadExecutor(1), DaskExecutor("local:1")):
        for name in ("name", "remote", "workers", "submit", "as_completed", "share", "close", "__enter__", "__exit__"):
            assert hasattr(type(ex), name) or name in vars(ex), (type(ex).__name__, name)
        ex.close()


def test_executor_for_a_cluster_spec_starts_nothing_until_used():
    assert isinstance(executor_for(""), SerialExecutor)
    ex = executor_for("local:0", x64=True)
    assert isinstance(ex, DaskExecutor) and ex.remote and ex.name == "local:0"
    ex.close()  # never started: nothing to shut down
    with pytest.raises(JaxcathError, match="local:N needs a worker count N from 1 to 256"):
        ex.start()
    with pytest.raises(JaxcathError, match="give local:N"):
        DaskExecutor("cluster9").start()
