"""The process's runtime: XLA flags, host devices, a self-repairing compile cache, and the two
small host utilities every room may use (atomic file writes, stage timings).

:func:`setup` is what the CLI calls first; scripts and notebooks call it before their first
JAX computation (``import jaxcath.runtime; jaxcath.runtime.setup()``). It is idempotent.

* **XLA flags** (read once, when JAX starts its backend): XLA:CPU's YNNPACK reduction fusion
  off (it made the distance kernels about 1.4x slower). ``JAXCATH_XLA_DEFAULTS=0`` leaves
  ``XLA_FLAGS`` alone. No virtual host devices: the solver runs one single-device program from
  several threads (:class:`~jaxcath.fit.LaneSolver`), so results do not depend on the device
  count, and a ``devices`` argument is only for experiments.
* **Persistent compile cache** in ``JAXCATH_CACHE_DIR`` (default ``~/.cache/jaxcath/xla``;
  empty turns it off): a second run with the same shapes loads the program in seconds instead
  of compiling it. JAX writes an entry in place and never rewrites one that exists, so a
  process killed mid-write leaves a truncated entry that every later run warns about and
  compiles around. :func:`repair_cache` finds such entries (they no longer decompress) and
  removes them, so the next compile writes them whole again.
* **Atomic writes** (:func:`atomic_path`, :func:`write_bytes_atomic`): every file jaxcath
  replaces in place is written beside it under one temporary-name scheme and renamed over it,
  so a reader sees the old file or the new one, never half of one.
* **Timings** (:func:`timed`): a stage's wall-clock seconds added into a timings dict.
"""

from __future__ import annotations

import contextlib
import importlib
import itertools
import json
import os
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "setup",
    "xla_flags",
    "default_cache_dir",
    "enable_cache",
    "repair_cache",
    "atomic_path",
    "write_bytes_atomic",
    "fsync_paths",
    "timed",
]

_CACHE_SUFFIX = "-cache"  # jax._src.lru_cache's entry suffix
_VERIFIED = ".jaxcath-verified.json"


def xla_flags(devices: int | None = None) -> str:
    """Add jaxcath's XLA:CPU options to ``XLA_FLAGS`` (unless set already) and return them.

    Only effective before JAX initialises its backend (the first computation or device query).
    ``devices`` asks for that many virtual host devices (the default is XLA's, one).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("JAXCATH_XLA_DEFAULTS", "1") != "1":
        return flags
    if "ynn_fusion_type" not in flags:
        flags += " --xla_cpu_experimental_ynn_fusion_type=-reduce"
    if devices is not None and "host_platform_device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={int(devices)}"
    os.environ["XLA_FLAGS"] = flags.strip()
    return os.environ["XLA_FLAGS"]


def default_cache_dir() -> str:
    """``JAXCATH_CACHE_DIR``, or ``~/.cache/jaxcath/xla``; empty means no cache."""
    return os.environ.get("JAXCATH_CACHE_DIR", str(Path.home() / ".cache" / "jaxcath" / "xla"))


def enable_cache(path: str | None = None, min_compile_time_s: float = 0.5) -> Path | None:
    """Use JAX's persistent compile cache in ``path`` (default :func:`default_cache_dir`),
    after removing damaged entries; returns the folder, or None when off or not writable."""
    path = default_cache_dir() if path is None else path
    if not path:
        return None
    import jax

    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache
    repair_cache(folder)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_time_s)
    return folder


def setup(cache: bool = True, devices: int | None = None) -> None:
    """XLA flags (:func:`xla_flags`) and, with ``cache``, the compile cache (:func:`enable_cache`)."""
    xla_flags(devices)
    if cache:
        enable_cache()


def _decompress(data: bytes) -> bytes:
    try:  # the codec JAX chose (zstandard when installed, else zlib)
        from jax._src.compilation_cache import decompress_executable
    except ImportError:  # pragma: no cover - a JAX without it: try both
        decompress_executable = None
    if decompress_executable is not None:
        return decompress_executable(data)
    try:
        # optional, and not a dependency: imported by name, so the type checker does not need it
        zstandard = importlib.import_module("zstandard")
        return zstandard.ZstdDecompressor().decompress(data)
    except ImportError:
        return zlib.decompress(data)


def repair_cache(folder: str | Path) -> list[str]:
    """Remove the entries of a JAX cache folder that no longer decompress; return their names.

    Entries checked before, unchanged since (same size and modification time, recorded in
    ``.jaxcath-verified.json``), are not read again, so a large healthy cache costs little.
    """
    folder = Path(folder)
    record_path = folder / _VERIFIED
    try:
        record = json.loads(record_path.read_text())
        if not isinstance(record, dict):
            record = {}
    except (OSError, ValueError):
        record = {}
    removed, seen = [], {}
    try:
        entries = [e for e in os.scandir(folder) if e.name.endswith(_CACHE_SUFFIX) and e.is_file()]
    except OSError:
        return removed
    for e in entries:
        try:
            st = e.stat()
        except OSError:
            continue
        stamp = [st.st_size, st.st_mtime_ns]
        if record.get(e.name) == stamp:
            seen[e.name] = stamp
            continue
        try:
            with open(e.path, "rb") as fh:
                data = fh.read()
            _decompress(data)
            seen[e.name] = stamp
        except OSError:
            continue
        except Exception:  # truncated or damaged: the next compile writes it again
            for p in (e.path, e.path[: -len(_CACHE_SUFFIX)] + "-atime"):
                try:
                    os.unlink(p)
                except OSError:
                    pass
            removed.append(e.name)
    if seen != record:
        try:  # a cache of what was checked: not worth an fsync
            write_bytes_atomic(record_path, json.dumps(seen).encode(), durable=False)
        except OSError:
            pass
    return removed


_TMP_COUNT = itertools.count()  # with the pid: no two writers (processes, threads) share a name


@contextlib.contextmanager
def atomic_path(path: str | Path, durable: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` when the block ends.

    The temporary name is ``.<name>.<pid>-<n>.part<suffix>``: hidden, unique to this writer,
    and with ``path``'s suffix, so a writer that picks the format by suffix (trimesh's
    ``export``) writes the right one. If the block fails (a full disk, Ctrl-C), the temporary
    file is removed and ``path`` is left as it was. ``durable``: the file is fsynced before the
    rename and its folder after, so a power cut leaves the old file or the new one, never a
    truncated one.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{next(_TMP_COUNT)}.part{path.suffix}")
    try:
        yield tmp
        if durable:
            fsync_paths([tmp])
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_paths([path.parent])


def write_bytes_atomic(path: str | Path, data: bytes, durable: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`): a reader, or a resumed run
    after SIGKILL or a power cut, sees the old file, the new one, or none, never half of one."""
    with atomic_path(path, durable) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def fsync_paths(paths) -> None:
    """fsync each file or folder of ``paths`` (a folder's fsync makes its new entries durable)."""
    for p in paths:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def timed(timings: dict, name: str) -> Iterator[None]:
    """Set ``timings[name]`` to the block's wall-clock seconds (also when it fails), replacing
    any earlier value (a run folder written again from a loaded result times its own writing)."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[name] = time.perf_counter() - t0
