"""Claimed run folders: a private staging folder per process, renamed into place exclusively.

A run folder is complete or absent, and two runs never write into one another's:

* :func:`claim_run_folder` claims the name before any work starts. It creates the staging
  folder ``root/.tmp-<run-id>`` with ``mkdir`` (exclusive: exactly one process can create it)
  and holds an advisory lock (``flock``) on it for the life of the run. A second run that asks
  for the same id finds the folder locked and stops at once with one line, before computing.
* :meth:`RunFolder.commit` renames the staging folder to ``root/<run-id>`` without replacing
  anything (``renameat2(RENAME_NOREPLACE)`` where the kernel has it), then releases the lock.
  :meth:`RunFolder.discard` removes it (on an error, Ctrl-C, SIGTERM or SIGHUP).
* A process killed with SIGKILL cannot clean up, but the kernel releases its lock. The next
  claim under the same root finds staging folders whose lock is free and removes them
  (:func:`remove_stale`); ``jaxcath export`` never accepts one.

A sweep streams its results into the staging folder block by block (:mod:`.store`). Once a block
is done the folder is *resumable* (``.resume/state.json`` and at least one ``.resume/block-*.json``):
then neither an interruption (:meth:`RunFolder.discard`) nor :func:`remove_stale` removes it,
and a later claim of the same explicit run id with ``resumable=True`` takes it over (its lock
and ``.owner``) instead of starting afresh; :attr:`RunFolder.resumed` says so.

The lock, not a recorded pid, decides whether a staging folder is alive: pids are reused, and
a lock dies with its process. ``.owner`` inside the folder records the pid, host and start
time for messages only; it is removed before the rename.
"""

from __future__ import annotations

import ctypes
import datetime as _dt
import errno
import json
import os
import secrets
import shutil
import socket
import time
from pathlib import Path

from ..config import check_run_id
from ..errors import JaxcathError, WriteError

try:  # POSIX; elsewhere the claim is the exclusive mkdir alone
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

__all__ = [
    "RunFolder",
    "claim_run_folder",
    "has_finished_blocks",
    "check_run_id",
    "new_run_id",
    "remove_stale",
    "STAGING_PREFIX",
    "RESUME_DIR",
    "WRITE_ERRNOS",
    "write_error",
]

#: Staging folders are ``root/.tmp-<run-id>``.
STAGING_PREFIX = ".tmp-"
#: A staging folder's in-progress state (:mod:`.store`): kept after an interruption, removed on commit.
RESUME_DIR = ".resume"
#: A staging folder whose lock is free is only taken as abandoned once it is this old (s): its
#: creator takes the lock right after ``mkdir``, and a cleaner must not race it in between.
STALE_AFTER_S = 10.0
_OWNER = ".owner"
#: OSError numbers that mean a run folder's file system will not take its files (full, over
#: quota, permission lost, read-only): the user's to fix, one line (:func:`write_error`).
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})
#: open() flags for a staging folder's lock: the folder itself, never through a symbolic link.
_DIR_FLAGS = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_NOFOLLOW", 0)


def new_run_id(prefix: str = "") -> str:
    """A run id unique per process: local time to the second plus 8 random hex digits (a clash
    is still possible in principle; :func:`claim_run_folder` then draws another)."""
    return f"{prefix}{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(4)}"


class RunFolder:
    """A claimed run folder being written (see the module docstring).

    Attributes
    ----------
    root : Path
        Where run folders go (``output.root``).
    run_id : str
        The folder's name.
    staging : Path
        ``root/.tmp-<run-id>``: write everything here.
    final : Path
        ``root/<run-id>``: where :meth:`commit` puts it.
    """

    def __init__(self, root: Path, run_id: str, staging: Path, fd: int | None, made: tuple[Path, ...] = ()):
        self.root, self.run_id, self.staging, self._fd = root, run_id, staging, fd
        self.final = root / run_id
        self.committed = False
        self.resumed = False  # taken over from an interrupted run of the same id
        self.kept = False  # discard() kept it: it holds finished blocks to resume from
        self._made = made  # folders the claim created (output.root and its parents), deepest first

    def fill(self, write) -> Path:
        """Call ``write(staging, run_id)`` and commit; discard the folder if anything fails
        (an error, Ctrl-C, SIGTERM). Returns the final path."""
        try:
            write(self.staging, self.run_id)
            return self.commit()
        except BaseException:
            self.discard()
            raise

    def commit(self) -> Path:
        """Rename the staging folder into place (never over an existing folder) and release it."""
        if self._fd is None and not self.committed:
            raise RuntimeError("this run folder was already discarded")
        (self.staging / _OWNER).unlink(missing_ok=True)
        shutil.rmtree(self.staging / RESUME_DIR, ignore_errors=True)  # the in-progress state goes with success
        try:
            _rename_noreplace(self.staging, self.final)
        except FileExistsError:
            self.discard()
            raise JaxcathError(
                f"output.run_id: '{self.final}' appeared while this run was writing it (another "
                "program made it); nothing was written, choose another run id"
            ) from None
        self.committed = True
        self._release()
        return self.final

    def discard(self) -> None:
        """Remove the staging folder, and ``output.root`` if the claim made it and it is empty
        (idempotent): a failed run leaves the file system as it found it. A resumable folder
        (finished blocks) is kept, unlocked, for the same command to resume (:attr:`kept`)."""
        if not self.committed and self._fd is not None and has_finished_blocks(self.staging):
            self.kept = True
            (self.staging / _OWNER).unlink(missing_ok=True)
        elif not self.committed and not self.kept:
            shutil.rmtree(self.staging, ignore_errors=True)
            for d in self._made:
                try:
                    d.rmdir()
                except OSError:
                    break
        self._release()

    def _release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the last descriptor releases the flock
            self._fd = None

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or not self.committed:
            self.discard()


def claim_run_folder(
    root: str | Path, run_id: str = "", prefix: str = "", key: str = "output.run_id", resumable: bool = False
) -> RunFolder:
    """Claim ``root/<run_id>`` for this process (a generated id when ``run_id`` is empty).

    Raises a one-line :class:`JaxcathError`, before any work, when ``root`` cannot be created
    or written, when the folder already exists (a symbolic link included), or when another live
    run is writing it. Abandoned staging folders under ``root`` are removed first.

    Parameters
    ----------
    root : str or Path
    run_id : str
        Explicit run id (exclusive), or empty for :func:`new_run_id` ``(prefix)``.
    prefix : str
        Prefix of generated ids (``cohort-``).
    key : str
        The config key named in messages.
    resumable : bool
        Take over a resumable staging folder of the same explicit ``run_id`` left by an
        interrupted run (the returned folder's ``resumed`` is then True).
    """
    root = Path(root)
    check_run_id(key, run_id)
    made = tuple(p for p in [root, *root.parents] if not os.path.lexists(p))
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise JaxcathError(
            f"output.root: cannot create '{root}': {exc.strerror or exc}; choose a writable folder"
        ) from None
    if not root.is_dir():
        raise JaxcathError(f"output.root: '{root}' is not a folder; choose another output.root")
    if not os.access(root, os.W_OK | os.X_OK):
        raise JaxcathError(f"output.root: '{root}' is not writable; choose a writable folder")
    remove_stale(root)
    for _ in range(20):  # generated ids: a fresh one on the (unlikely) collision
        name = run_id or new_run_id(prefix)
        final = root / name
        if os.path.lexists(final):
            if run_id:
                kind = "a symbolic link" if final.is_symlink() else ("a file" if not final.is_dir() else "a folder")
                raise JaxcathError(f"{key}: '{final}' already exists ({kind}); choose another run id")
            continue
        staging = root / f"{STAGING_PREFIX}{name}"
        if run_id and resumable and has_finished_blocks(staging):
            taken = _take_over(root, name, staging, made)
            if taken is not None:
                return taken
        try:
            os.mkdir(staging)
        except FileExistsError:
            if _try_remove_stale(staging):
                try:
                    os.mkdir(staging)
                except FileExistsError:
                    pass
                else:
                    return _own(root, name, staging, made)
            if run_id:
                raise JaxcathError(
                    f"{key}: another jaxcath run{_owner_text(staging)} is writing '{final}'; wait "
                    "for it to finish or choose another run id"
                ) from None
            continue
        except OSError as exc:
            if exc.errno == errno.ENAMETOOLONG:
                raise JaxcathError(f"{key}: the name is too long for this file system; use a shorter run id") from None
            raise JaxcathError(
                f"output.root: cannot write in '{root}': {exc.strerror or exc}; choose a writable folder"
            ) from None
        return _own(root, name, staging, made)
    raise JaxcathError(f"output.root: could not claim a fresh run id in '{root}'; try again")


def _own(root: Path, name: str, staging: Path, made: tuple[Path, ...]) -> RunFolder:
    fd = None
    try:
        if fcntl is not None:
            fd = os.open(staging, _DIR_FLAGS)
            fcntl.flock(fd, fcntl.LOCK_EX)  # blocking: a cleaner only holds a young folder's lock briefly
        owner = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": _dt.datetime.now().isoformat(timespec="seconds"),
        }
        (staging / _OWNER).write_text(json.dumps(owner) + "\n")
    except BaseException:
        if fd is not None:
            os.close(fd)
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return RunFolder(root, name, staging, fd, made)


def has_finished_blocks(staging: Path) -> bool:
    """Whether ``staging`` holds a resumable sweep: its state and at least one finished block."""
    res = Path(staging) / RESUME_DIR
    try:
        return (res / "state.json").is_file() and any(
            p.name.startswith("block-") and p.suffix == ".json" for p in res.iterdir()
        )
    except OSError:
        return False


def write_error(exc: BaseException, folder: Path, need_bytes: float | None = None) -> WriteError | None:
    """The one-line error for ``exc``, an OSError of :data:`WRITE_ERRNOS` met writing into
    ``folder`` (a staging folder, or a folder inside one), else None (not the user's to fix).

    It names the staging folder, the space the run needs (``need_bytes``, an estimate:
    :func:`~jaxcath.study.estimate.estimate_run_folder`) and what is free there, and says
    whether the finished blocks are kept for the same command to resume them: as
    :meth:`RunFolder.discard` decides, from the outermost staging folder (a cohort's)."""
    code = getattr(exc, "errno", None)
    if not isinstance(exc, OSError) or code not in WRITE_ERRNOS:
        return None
    folder = Path(folder)
    top = next((p for p in reversed([folder, *folder.parents]) if p.name.startswith(STAGING_PREFIX)), folder)
    try:
        free = f", {_megabytes(shutil.disk_usage(top if top.is_dir() else top.parent).free)} free"
    except OSError:
        free = ""
    need = f"; the run needs about {_megabytes(need_bytes)} there{free}" if need_bytes else free.replace(",", ";", 1)
    fix = "free some space" if code in (errno.ENOSPC, errno.EDQUOT) else "make it writable again"
    if has_finished_blocks(top):
        then = (
            f"its finished blocks are kept, so then the same command with output.run_id="
            f"{top.name.removeprefix(STAGING_PREFIX)} resumes it"
        )
    else:
        then = "nothing was kept; then run the command again (or choose another output.root)"
    return WriteError(f"output.root: cannot write {top} ({os.strerror(code).lower()}){need}; {fix}: {then}")


def _megabytes(n: float) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


def _take_over(root: Path, name: str, staging: Path, made: tuple[Path, ...]) -> RunFolder | None:
    """Lock an interrupted run's resumable staging folder for this process (None if a live
    run holds it: the caller then refuses the id)."""
    if fcntl is None or staging.is_symlink():  # pragma: no cover
        return None
    try:
        fd = _lock_if_free(staging)
    except OSError:
        return None
    if fd is None:
        return None
    try:
        owner = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": _dt.datetime.now().isoformat(timespec="seconds"),
            "resumed": True,
        }
        (staging / _OWNER).write_text(json.dumps(owner) + "\n")
    except BaseException:
        os.close(fd)
        raise
    folder = RunFolder(root, name, staging, fd, made)
    folder.resumed = True
    return folder


def remove_stale(root: Path) -> list[Path]:
    """Remove the abandoned staging folders under ``root`` (lock free, older than
    :data:`STALE_AFTER_S`, nothing to resume); returns what was removed."""
    out = []
    try:
        entries = list(os.scandir(root))
    except OSError:
        return out
    for e in entries:
        if (
            e.name.startswith(STAGING_PREFIX)
            and not has_finished_blocks(Path(e.path))
            and _try_remove_stale(Path(e.path))
        ):
            out.append(Path(e.path))
    return out


def _lock_if_free(staging: Path) -> int | None:
    """A descriptor of ``staging`` holding its lock, or None when a live run holds it
    (OSError when it cannot be opened). POSIX only: callers check ``fcntl`` first."""
    assert fcntl is not None
    fd = os.open(staging, _DIR_FLAGS)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def is_live(staging: Path) -> bool:
    """Whether a live process holds ``staging`` (its lock is taken)."""
    if fcntl is None:  # pragma: no cover
        return True
    try:
        fd = _lock_if_free(staging)
    except OSError:
        return False
    if fd is None:
        return True
    os.close(fd)
    return False


def _try_remove_stale(staging: Path) -> bool:
    """Remove ``staging`` if its owner is gone; True if it was removed (or is gone)."""
    if fcntl is None:  # pragma: no cover
        return False
    if staging.is_symlink() or not staging.is_dir():
        return False  # not one of ours: leave it alone
    try:
        fd = _lock_if_free(staging)
    except FileNotFoundError:
        return True
    except OSError:
        return False
    if fd is None:
        return False  # a live run holds it
    try:
        try:
            age = time.time() - os.fstat(fd).st_mtime
        except OSError:
            return False
        if age < STALE_AFTER_S and not _owner_gone(staging):
            return False  # just created; its owner is about to lock it
        shutil.rmtree(staging, ignore_errors=True)
        return not os.path.lexists(staging)
    finally:
        os.close(fd)


def _owner(staging: Path) -> dict:
    try:
        return json.loads((staging / _OWNER).read_text())
    except (OSError, ValueError):
        return {}


def _owner_gone(staging: Path) -> bool:
    """True when ``.owner`` names a process on this host that no longer exists."""
    o = _owner(staging)
    if o.get("host") != socket.gethostname() or not isinstance(o.get("pid"), int):
        return False
    try:
        os.kill(o["pid"], 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def _owner_text(staging: Path) -> str:
    o = _owner(staging)
    return f" (pid {o['pid']} on {o.get('host', '?')})" if isinstance(o.get("pid"), int) else ""


def _rename_noreplace(src: Path, dst: Path) -> None:
    """``rename(src, dst)`` that fails with FileExistsError instead of replacing ``dst``.

    ``os.rename`` silently replaces an empty folder at ``dst``; Linux's ``renameat2`` with
    ``RENAME_NOREPLACE`` makes the check and the rename one atomic step."""
    fn = None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        pass
    if fn is not None:
        at_fdcwd, noreplace = -100, 1
        if fn(at_fdcwd, os.fsencode(src), at_fdcwd, os.fsencode(dst), noreplace) == 0:
            return
        err = ctypes.get_errno()
        if err == errno.EEXIST:
            raise FileExistsError(err, os.strerror(err), str(dst))
        if err not in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
            raise OSError(err, os.strerror(err), str(dst))
    if os.path.lexists(dst):  # no renameat2 here: the claim already excludes other jaxcath runs
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(dst))
    os.rename(src, dst)
