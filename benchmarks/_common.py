"""What every benchmark shares: the machine header it prints first, and its timers.

A benchmark's numbers mean little without the machine, the software and the commit they came
from, so each script prints :func:`machine_header` before its results (and benchmarks/README.md
quotes it with them), instead of each writing its own. Timing is :func:`timed` (one region)
or :func:`best_of` (the fastest of n calls); both wait for JAX's asynchronous results.

Standard library only at import; JAX is asked about only when the script has imported it (so
``runtime.setup()`` and XLA flags come first, and numpy-only benchmarks stay JAX-free).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["ROOT", "machine_header", "print_header", "Timer", "timed", "best_of"]


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return " ".join(line.split(":", 1)[1].split())
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        return float("nan")


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _nvidia_gpus() -> str:
    """GPUs nvidia-smi lists (name and memory), or "" without one: seen even when JAX runs on the CPU."""
    try:
        out = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=20,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    rows = [" ".join(r.split()) for r in out.stdout.splitlines() if r.strip()] if out.returncode == 0 else []
    return "; ".join(rows)


def _jax_part() -> str:
    """``, jax <version> (<backend>: <devices>)`` if this process imported JAX (not imported here)."""
    jax = sys.modules.get("jax")
    if jax is None:
        return ""
    devs = jax.devices()
    kinds = sorted({d.device_kind for d in devs})
    x64 = ", x64" if jax.config.jax_enable_x64 else ""
    return f", jax {jax.__version__} ({jax.default_backend()}{x64}: {len(devs)} x {', '.join(kinds)})"


def _git_commit() -> str:
    """Short commit of the repository, ``+changes`` when tracked files differ from it."""
    try:
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return "no git"
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "no git"


def machine_header(**extra: object) -> str:
    """Two lines: the machine, then the software and where the code came from.

    ``machine: <CPU model>, <n> cores (<k> usable), <m> GiB, load <1-min average>; GPU: <...>``
    ``software: python, numpy[, jax (backend: devices)]; jaxcath <commit>; <UTC date and time>``

    Keyword arguments are appended to the second line as ``key value`` (e.g.
    ``solver_threads=4``). The load average says whether the machine was shared, which the
    timings below it depend on.
    """
    import numpy as np

    try:
        load = f"{os.getloadavg()[0]:.2f}"
    except OSError:
        load = "?"
    gpu = _nvidia_gpus() or "none"
    machine = (
        f"machine: {_cpu_model()}, {os.cpu_count()} cores ({_usable_cores()} usable), "
        f"{_memory_gib():.1f} GiB, load {load}; GPU: {gpu}"
    )
    when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    more = "".join(f"; {k.replace('_', ' ')} {v}" for k, v in extra.items())
    software = (
        f"software: python {platform.python_version()}, numpy {np.__version__}{_jax_part()}; "
        f"jaxcath {_git_commit()}; {when}{more}"
    )
    return machine + "\n" + software


def print_header(**extra: object) -> None:
    """Print :func:`machine_header` (flushed, so it comes before a long first measurement)."""
    print(machine_header(**extra), flush=True)


def _block(out: Any) -> Any:
    """Wait for JAX's asynchronous results in ``out`` (any pytree); other values pass through."""
    jax = sys.modules.get("jax")
    return jax.block_until_ready(out) if jax is not None else out


class Timer:
    """Seconds of a :func:`timed` region: ``s`` (NaN until the region ends)."""

    s: float = float("nan")

    def __repr__(self) -> str:
        return f"Timer({self.s:.4f} s)"


@contextmanager
def timed(into: dict[str, float] | None = None, key: str = "") -> Iterator[Timer]:
    """Time a region: ``with timed() as t: ...`` then ``t.s`` seconds (wall clock).

    With ``into`` and ``key``, also adds the seconds to ``into[key]`` (stage splits). A region
    that starts JAX work should end with a value it waits for (``jax.block_until_ready``), or
    time it with :func:`best_of`, which waits itself.
    """
    t = Timer()
    t0 = time.perf_counter()
    try:
        yield t
    finally:
        t.s = time.perf_counter() - t0
        if into is not None:
            into[key] = into.get(key, 0.0) + t.s


def best_of(fn: Callable[[], Any], n: int = 3, warmup: int = 0) -> tuple[float, list[float], Any]:
    """Call ``fn()`` ``warmup`` times untimed, then ``n`` times timed, each waited for.

    Returns ``(best, times, last)``: the fastest call in seconds, every timed call's seconds
    in order, and the last call's result.
    """
    out = None
    for _ in range(warmup):
        out = _block(fn())
    times = []
    for _ in range(max(1, n)):
        t0 = time.perf_counter()
        out = _block(fn())
        times.append(time.perf_counter() - t0)
    return min(times), times, out
