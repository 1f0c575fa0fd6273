"""The chunked result store of a sweep: ``results.zarr`` (Zarr v3), written block by block.

A sweep is solved in blocks of consecutive configurations (:mod:`jaxcath.study.blocks`). Each
block's results go into its rows of ``results.zarr`` as soon as it is done, and a marker file
records it; a run killed at any moment (SIGKILL included) keeps every marked block, and the
same command with the same ``output.run_id`` continues from there (:class:`ResultStore`).

Layout (readable without jaxcath: ``zarr.open_group(path, mode="r")``, or any Zarr v3 reader):
one array per key of :data:`~jaxcath.fit.solution.GRID_FIELDS`, shape (C, J, ...) like ``trajectories.npz`` (C
configurations, J positions padded), chunked one block of configurations by all positions, so
each block writes whole chunks exactly once. The group's attributes hold ``names`` (C,),
``block_configs``, ``layout`` (this module's :data:`LAYOUT`) and ``aorta``. Catheter points are
not stored: they are a function of the pose, the bending vectors and the design, recomputed
where they are needed (:func:`jaxcath.study.blocks.catheter_points`).

In-progress state (never in a finished folder): ``.resume/state.json`` (the configuration's
fingerprint, the block plan) and ``.resume/block-<k>.json`` per finished block (its lane status
counts, timings and ``chunks``: the SHA-256 of each of its chunk files, None for a chunk of fill
values alone, which Zarr does not write), each written atomically after that block's chunk
files and their folders are fsynced. A marker is never trusted alone: a resumed run checks every
finished block's chunk files against it (:meth:`ResultStore.verify_finished`) and solves a
block that fails (a chunk missing, truncated, changed) again, and it rewrites the store's
metadata (``zarr.json`` files) where they are not what this sweep writes.

Writing the store or a marker into a full disk (or one that lost its permission) is one line
(:func:`~jaxcath.output.staging.write_error`); no half-written file is left.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..config import to_toml
from ..errors import JaxcathError, one_line
from ..fit.solution import GRID_FIELDS, trailing_shape
from ..runtime import fsync_paths, write_bytes_atomic
from ..study.blocks import BlockRecord
from ..study.estimate import estimate_run_folder
from .staging import RESUME_DIR, write_error

if TYPE_CHECKING:
    import zarr

__all__ = [
    "LAYOUT",
    "RunState",
    "ResultStore",
    "RESUME_DIR",
    "STORE_NAME",
    "write_json_atomic",
    "write_bytes_atomic",
    "fsync_paths",
    "tree_hash",
    "read_store",
    "sweep_fingerprint",
    "anatomy_fingerprint",
    "open_store",
]

STORE_NAME = "results.zarr"
LAYOUT = "jaxcath-results/1"


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON to ``path`` atomically and durably (:func:`~jaxcath.runtime.write_bytes_atomic`)."""
    write_bytes_atomic(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def sweep_fingerprint(cfg, aorta) -> str:
    """SHA-256 of what decides a sweep's results: the resolved configuration without its
    ``output`` table (where results go, figures, progress bars) and the anatomy's arrays."""
    h = hashlib.sha256(to_toml(dataclasses.replace(cfg, output=type(cfg.output)())).encode())
    _hash_anatomy(h, aorta)
    return h.hexdigest()


def anatomy_fingerprint(aorta) -> str:
    """SHA-256 of the anatomy's arrays alone (part of :func:`sweep_fingerprint`): a resume
    state records it so a refused resume can say that the anatomy, not the configuration,
    changed."""
    return _hash_anatomy(hashlib.sha256(), aorta).hexdigest()


def _hash_anatomy(h, aorta):
    ends = () if aorta.end_faces is None else (aorta.end_faces,)  # which faces are wall decides eq. (10)
    for a in (aorta.vertices, aorta.faces, aorta.centerline, *ends):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype, a.shape)).encode() + a.tobytes())
    return h


def open_store(folder: Path, cfg, key: str = "output.run_id", restart: bool = False):
    """The ``store`` argument of :func:`~jaxcath.study.sweep.run_sweep` for a run folder being
    written: it opens (or, resuming, reopens) ``folder/results.zarr``; ``restart``: a store of
    another sweep there starts afresh instead of being refused (:class:`RunState`)."""

    def make(aorta, names, J, K, block_configs):
        return ResultStore(
            folder,
            sweep_fingerprint(cfg, aorta),
            names,
            J,
            K,
            block_configs,
            attrs={"aorta": aorta.name},
            key=key,
            restart=restart,
            anatomy=anatomy_fingerprint(aorta),
            need_bytes=estimate_run_folder(cfg, aorta),
        )

    return make


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def tree_hash(folder: Path) -> str:
    """SHA-256 over a folder's files (relative path and content, sorted): one hash for a Zarr store."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        h.update(f.relative_to(folder).as_posix().encode() + b"\0" + sha256_file(f).encode() + b"\n")
    return h.hexdigest()


class RunState:
    """The resume state of a run being written: ``folder/.resume/state.json`` and one
    ``block-<k>.json`` per finished unit (a sweep's block k, an int; a cohort's patient,
    k = ``"patient-<name>"``).

    ``state`` (a JSON-able dict holding the fingerprint) is written on first use; a folder
    holding another state is refused with one line naming ``key``, or with ``restart``, its
    finished units are dropped and it starts afresh (a cohort's patient: the cohort's own state
    already matched, so only that patient's spec or resolved settings changed).
    """

    def __init__(
        self,
        folder: Path,
        state: dict,
        key: str = "output.run_id",
        what: str = "configuration or anatomy",
        restart: bool = False,
    ):
        import shutil

        self.folder = Path(folder)
        self.resume = self.folder / RESUME_DIR
        old = self._read("state.json")
        if old is not None and old != state and restart:
            shutil.rmtree(self.resume)
            old = None
        if old is not None and old != state:
            run = self.folder.name.removeprefix(".tmp-")
            if "anatomy" in state and old.get("anatomy") not in (None, state["anatomy"]):
                # the same command on a changed mesh: rerunning it cannot help
                raise JaxcathError(
                    f"{key}: '{run}' holds an interrupted run on another anatomy (the mesh, its "
                    "units, its centre line or its repair changed since it started); restore them to "
                    "resume it, or choose another run id to start afresh"
                )
            if "anatomy" in state and old.get("anatomy") == state["anatomy"]:
                what = "configuration"  # the anatomy is the same: it is the configuration that changed
            raise JaxcathError(
                f"{key}: '{run}' holds an interrupted run of a different {what}; rerun it with "
                "the command and configuration it was started with to resume it, or choose another "
                "run id"
            )
        self.new = old is None
        self.state = state

    def _read(self, name: str) -> dict | None:
        try:
            return json.loads((self.resume / name).read_text())
        except (OSError, ValueError):
            return None

    def start(self) -> None:
        """Write the state (after whatever must exist before it: a store's arrays)."""
        if self.new:
            self.resume.mkdir(exist_ok=True)
            write_json_atomic(self.resume / "state.json", self.state)
            self.new = False

    def done(self, k: int | str) -> dict | None:
        """Unit ``k``'s record if it is finished, else None."""
        return self._read(f"block-{k}.json")

    def mark(self, k: int | str, record: dict) -> None:
        """Record unit ``k`` as finished (atomically)."""
        write_json_atomic(self.resume / f"block-{k}.json", record)

    def unmark(self, k: int | str) -> None:
        """Record unit ``k`` as not finished (its data failed their check: it is done again)."""
        (self.resume / f"block-{k}.json").unlink(missing_ok=True)

    def finish(self) -> None:
        """Remove the resume state (the folder is about to be committed)."""
        import shutil

        shutil.rmtree(self.resume, ignore_errors=True)


class ResultStore:
    """``folder/results.zarr`` and its resume state (:class:`RunState`).

    Parameters
    ----------
    folder : Path
        The (staging) run folder.
    fingerprint : str
        SHA-256 of everything that decides the results (:func:`sweep_fingerprint`); a store
        made under another fingerprint is refused.
    names : list of str
        The C configuration names.
    J, K, block_configs : int
        Positions (padded), actuator slots, configurations per block.
    attrs : dict
        More group attributes (``aorta``).
    need_bytes : float, optional
        The run folder's estimated size, for the line a full disk gives.
    """

    def __init__(
        self,
        folder: Path,
        fingerprint: str,
        names,
        J: int,
        K: int,
        block_configs: int,
        attrs: dict | None = None,
        key: str = "output.run_id",
        restart: bool = False,
        need_bytes: float | None = None,
        anatomy: str | None = None,
    ):
        import zarr

        self.folder = Path(folder)
        self.path = self.folder / STORE_NAME
        self.C, self.J, self.K, self.bc = len(names), int(J), int(K), int(block_configs)
        self.n_blocks = -(-self.C // self.bc)
        self.need_bytes = need_bytes
        self.run_state = RunState(
            self.folder,
            {
                "fingerprint": fingerprint,
                "configurations": self.C,
                "positions": self.J,
                "actuators": self.K,
                "block_configs": self.bc,
                "blocks": self.n_blocks,
                "layout": LAYOUT,
                **({"anatomy": anatomy} if anatomy else {}),
            },
            key,
            restart=restart,
        )
        group_attrs = {"names": [str(n) for n in names], "block_configs": self.bc, "layout": LAYOUT, **(attrs or {})}
        with self._writing():
            if self.run_state.new:  # a new store: arrays first, then the state that makes the folder resumable
                self._create(self.path, group_attrs)
                fsync_paths([*self.path.rglob("*"), self.path])
                self.run_state.start()
                fsync_paths([self.folder])
            else:
                self._repair_metadata(group_attrs)
        self.group = zarr.open_group(self.path, mode="r+")

    def _create(self, where, attrs: dict) -> None:
        """The group and its empty arrays at ``where`` (a path, or a Zarr store)."""
        import zarr

        g = zarr.open_group(where, mode="w", attributes=attrs)
        for name, col in GRID_FIELDS.items():
            shape = (self.C, self.J) + trailing_shape(col.kind, self.K)
            g.create_array(name, shape=shape, chunks=(self.bc,) + shape[1:], dtype=col.dtype, fill_value=col.fill)

    def _repair_metadata(self, attrs: dict) -> None:
        """A resumed store's ``zarr.json`` files (the group's, each array's) rewritten where they
        are not the bytes this sweep writes (deleted, truncated, edited); the chunks are checked
        block by block (:meth:`verify_finished`)."""
        from zarr.storage import MemoryStore

        want: dict = {}
        self._create(MemoryStore(store_dict=want), attrs)
        for key, buf in want.items():
            path, data = self.path / key, buf.to_bytes()
            try:
                same = path.read_bytes() == data
            except OSError:
                same = False
            if not same:
                path.parent.mkdir(parents=True, exist_ok=True)
                write_bytes_atomic(path, data)

    @contextlib.contextmanager
    def _writing(self):
        """A full disk (or a lost permission) while writing the store is one line."""
        try:
            yield
        except OSError as exc:
            err = write_error(exc, self.folder, self.need_bytes)
            if err is None:
                raise
            raise err from None

    def rows(self, k: int) -> slice:
        """Configuration rows of block ``k``."""
        return slice(k * self.bc, min((k + 1) * self.bc, self.C))

    def done(self, k: int) -> BlockRecord | None:
        """Block ``k``'s record if it is complete, else None."""
        record = self.run_state.done(k)
        return None if record is None else BlockRecord.from_json(record)

    def write_block(self, k: int, grids: dict[str, np.ndarray], record: BlockRecord) -> BlockRecord:
        """Block ``k``'s arrays (rows :meth:`rows` ``(k)`` of each grid field), their chunk files
        and folders fsynced, then its marker: ``record`` with the chunks' checksums
        (:meth:`checksums`) as ``chunks``, which it returns."""
        sl = self.rows(k)
        with self._writing():
            for name in GRID_FIELDS:
                _array(self.group, name)[sl] = grids[name]
            sums = self.checksums(k)
            files = [self.path / rel for rel, h in sums.items() if h is not None]
            folders = {q for rel in sums for q in (self.path / rel).parents if q.is_relative_to(self.path)}
            fsync_paths(files + sorted(q for q in folders if q.is_dir()))
            record = record._replace(chunks=sums)
            self.run_state.mark(k, record.to_json())
        return record

    def chunk_files(self, k: int) -> list[str]:
        """Block ``k``'s chunk files, relative to the store: one per array (its rows, every
        position), none where an array has no element."""
        out = []
        for name in GRID_FIELDS:
            arr = _array(self.group, name)
            for rest in itertools.product(*(range(n) for n in arr.cdata_shape[1:])):
                out.append(f"{name}/{arr.metadata.encode_chunk_key((k, *rest))}")
        return out

    def checksums(self, k: int) -> dict[str, str | None]:
        """SHA-256 of each of block ``k``'s chunk files (None: no file, a chunk of fill values)."""
        return {
            rel: sha256_file(self.path / rel) if (self.path / rel).is_file() else None for rel in self.chunk_files(k)
        }

    def verify(self, k: int, record: BlockRecord) -> str:
        """Why block ``k``'s chunk files are not those its marker ``record`` recorded, or ''."""
        want = record.chunks
        if not isinstance(want, dict):
            return "its marker records no checksums (an older jaxcath wrote it)"
        files = self.chunk_files(k)
        if sorted(want) != sorted(files):
            return "its marker records other chunk files"
        for rel in files:
            path, what = self.path / rel, f"{STORE_NAME}/{rel}"
            if want[rel] is None:
                if os.path.lexists(path):
                    return f"{what} appeared"
            elif not path.is_file():
                return f"{what} is missing"
            elif path.stat().st_size == 0:
                return f"{what} is empty"
            elif sha256_file(path) != want[rel]:
                return f"{what} changed"
        return ""

    def verify_finished(self) -> dict[int, str]:
        """Check every finished block's chunk files against its marker (:meth:`verify`); a block
        that fails loses its marker, so it is solved again, never read back. Returns
        ``{block: why}`` of those."""
        bad = {}
        for k in range(self.n_blocks):
            record = self.done(k)
            if record is not None and (why := self.verify(k, record)):
                bad[k] = why
                self.run_state.unmark(k)
        return bad

    def read_block(self, k: int) -> dict[str, np.ndarray]:
        sl = self.rows(k)
        return {name: np.asarray(_array(self.group, name)[sl]) for name in GRID_FIELDS}

    def finish(self) -> None:
        """Remove the resume state (the folder is about to be committed)."""
        self.run_state.finish()


def _array(group: zarr.Group, name: str) -> zarr.Array:
    """The array ``name`` of a store's group (a group by that name: a damaged store)."""
    import zarr

    arr = group[name]
    if not isinstance(arr, zarr.Array):
        raise TypeError(f"{name} is a group, not an array")
    return arr


def read_store(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """A finished store's attributes and every array (numpy)."""
    import zarr

    try:
        g = zarr.open_group(Path(path), mode="r")
        return dict(g.attrs), {name: np.asarray(_array(g, name)[...]) for name in GRID_FIELDS if name in g}
    except Exception as exc:  # zarr (and its codecs) raise several types for a missing or damaged store
        raise JaxcathError(f"{path}: not a readable Zarr store ({one_line(exc)}); the run folder is damaged") from None
