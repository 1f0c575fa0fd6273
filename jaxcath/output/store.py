"""The chunked result store of a sweep: ``results.zarr`` (Zarr v3), written block by block.

A sweep is solved in blocks of consecutive configurations (:mod:`jaxcath.study.blocks`). Each
block's results go into its rows of ``results.zarr`` as soon as it is done, and a marker file
records it; a run killed at any moment (SIGKILL included) keeps every marked block, and the
same command with the same ``output.run_id`` continues from there (:class:`ResultStore`).

Layout (readable without jaxcath: ``zarr.open_group(path, mode="r")``, or any Zarr v3 reader):
one array per key of :data:`~jaxcath.study.blocks.GRID_FIELDS`, shape (C, J, ...) like ``trajectories.npz`` (C
configurations, J positions padded), chunked one block of configurations by all positions, so
each block writes whole chunks exactly once. The group's attributes hold ``names`` (C,),
``block_configs``, ``layout`` (this module's :data:`LAYOUT`) and ``aorta``. Catheter points are
not stored: they are a function of the pose, the bending vectors and the design, recomputed
where they are needed (:func:`jaxcath.study.blocks.catheter_points`).

In-progress state (never in a finished folder): ``.resume/state.json`` (the configuration's
fingerprint, the block plan) and ``.resume/block-<k>.json`` per finished block (its lane status
counts and timings), each written atomically after that block's arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..errors import JaxcathError
from ..study.blocks import GRID_FIELDS, trailing_shape
from .staging import RESUME_DIR

__all__ = ["LAYOUT", "RunState", "ResultStore", "RESUME_DIR", "STORE_NAME", "write_json_atomic", "tree_hash",
           "read_store",
           "sweep_fingerprint", "open_store"]

STORE_NAME = "results.zarr"
LAYOUT = "jaxcath-results/1"

def write_json_atomic(path: Path, obj) -> None:
    """Write JSON to ``path`` through a temporary file and a rename: a reader (or a resumed run
    after SIGKILL) sees the old file, the new one, or none, never half of one."""
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w") as fh:
        fh.write(json.dumps(obj, indent=1, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def sweep_fingerprint(cfg, aorta) -> str:
    """SHA-256 of what decides a sweep's results: the resolved configuration without its
    ``output`` table (where results go, figures, progress bars) and the anatomy's arrays."""
    import dataclasses

    from ..config import to_toml

    h = hashlib.sha256(to_toml(dataclasses.replace(cfg, output=type(cfg.output)())).encode())
    ends = () if aorta.end_faces is None else (aorta.end_faces,)  # which faces are wall decides eq. (10)
    for a in (aorta.vertices, aorta.faces, aorta.centerline, *ends):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype, a.shape)).encode() + a.tobytes())
    return h.hexdigest()


def open_store(folder: Path, cfg, key: str = "output.run_id", restart: bool = False):
    """The ``store`` argument of :func:`~jaxcath.study.sweep.run_sweep` for a run folder being
    written: it opens (or, resuming, reopens) ``folder/results.zarr``; ``restart``: a store of
    another sweep there starts afresh instead of being refused (:class:`RunState`)."""
    def make(aorta, names, J, K, block_configs):
        return ResultStore(folder, sweep_fingerprint(cfg, aorta), names, J, K, block_configs,
                           attrs={"aorta": aorta.name}, key=key, restart=restart)
    return make


def tree_hash(folder: Path) -> str:
    """SHA-256 over a folder's files (relative path and content, sorted): one hash for a Zarr store."""
    from .rundir import sha256_file

    h = hashlib.sha256()
    for f in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        h.update(f.relative_to(folder).as_posix().encode() + b"\0" + sha256_file(f).encode() + b"\n")
    return h.hexdigest()


class RunState:
    """The resume state of a run being written: ``folder/.resume/state.json`` and one
    ``block-<k>.json`` per finished unit (a sweep's block, a cohort's patient).

    ``state`` (a JSON-able dict holding the fingerprint) is written on first use; a folder
    holding another state is refused with one line naming ``key``, or with ``restart``, its
    finished units are dropped and it starts afresh (a cohort's patient: the cohort's own state
    already matched, so only that patient's spec or resolved settings changed).
    """

    def __init__(self, folder: Path, state: dict, key: str = "output.run_id", what: str = "configuration or anatomy",
                 restart: bool = False):
        import shutil

        self.folder = Path(folder)
        self.resume = self.folder / RESUME_DIR
        old = self._read("state.json")
        if old is not None and old != state and restart:
            shutil.rmtree(self.resume)
            old = None
        if old is not None and old != state:
            raise JaxcathError(f"{key}: '{self.folder.name.removeprefix('.tmp-')}' holds an interrupted run of a "
                               f"different {what}; rerun it with the same command to resume it, or choose another "
                               "run id")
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

    def done(self, k: int) -> dict | None:
        """Unit ``k``'s record if it is finished, else None."""
        return self._read(f"block-{k}.json")

    def mark(self, k: int, record: dict) -> None:
        """Record unit ``k`` as finished (atomically)."""
        write_json_atomic(self.resume / f"block-{k}.json", record)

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
    """

    def __init__(self, folder: Path, fingerprint: str, names, J: int, K: int, block_configs: int,
                 attrs: dict | None = None, key: str = "output.run_id", restart: bool = False):
        import zarr

        self.folder = Path(folder)
        self.path = self.folder / STORE_NAME
        self.C, self.J, self.K, self.bc = len(names), int(J), int(K), int(block_configs)
        self.n_blocks = -(-self.C // self.bc)
        self.run_state = RunState(self.folder, {
            "fingerprint": fingerprint, "configurations": self.C, "positions": self.J, "actuators": self.K,
            "block_configs": self.bc, "blocks": self.n_blocks, "layout": LAYOUT}, key, restart=restart)
        if self.run_state.new:  # a new store: arrays first, then the state that makes the folder resumable
            g = zarr.open_group(self.path, mode="w", attributes={
                "names": [str(n) for n in names], "block_configs": self.bc, "layout": LAYOUT, **(attrs or {})})
            for name, (dtype, fill, kind) in GRID_FIELDS.items():
                shape = (self.C, self.J) + trailing_shape(kind, self.K)
                g.create_array(name, shape=shape, chunks=(self.bc,) + shape[1:], dtype=dtype, fill_value=fill)
            self.run_state.start()
        self.group = zarr.open_group(self.path, mode="r+")

    def rows(self, k: int) -> slice:
        """Configuration rows of block ``k``."""
        return slice(k * self.bc, min((k + 1) * self.bc, self.C))

    def done(self, k: int) -> dict | None:
        """Block ``k``'s record if it is complete, else None."""
        return self.run_state.done(k)

    def write_block(self, k: int, grids: dict[str, np.ndarray], record: dict) -> None:
        """Block ``k``'s arrays (rows :meth:`rows` ``(k)`` of each grid field), then its marker."""
        sl = self.rows(k)
        for name in GRID_FIELDS:
            self.group[name][sl] = grids[name]
        self.run_state.mark(k, record)

    def read_block(self, k: int) -> dict[str, np.ndarray]:
        sl = self.rows(k)
        return {name: np.asarray(self.group[name][sl]) for name in GRID_FIELDS}

    def finish(self) -> None:
        """Remove the resume state (the folder is about to be committed)."""
        self.run_state.finish()


def read_store(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """A finished store's attributes and every array (numpy)."""
    import zarr

    try:
        g = zarr.open_group(Path(path), mode="r")
    except Exception as exc:  # zarr raises several types for a missing or damaged store
        raise JaxcathError(f"{path}: not a readable Zarr store ({exc}); the run folder is damaged") from None
    return dict(g.attrs), {name: np.asarray(g[name][...]) for name in GRID_FIELDS if name in g}
