"""The sweep's typed records: Solutions and its grids, BlockRecord, SpacePads, and the runtime's
atomic write and timing helpers."""

from __future__ import annotations

import pickle
import time
from types import SimpleNamespace

import numpy as np
import pytest

from jaxcath.fit.solution import GRID_FIELDS, Solutions
from jaxcath.runtime import atomic_path, timed, write_bytes_atomic
from jaxcath.study.blocks import BlockRecord


def _batch(C: int, K: int):
    """The two fields of a DesignBatch that to_grids reads."""
    mask = np.ones((C, K), bool)
    mask[:, -1] = False
    return SimpleNamespace(actuator_length=np.full((C, K), 10.0), actuator_mask=mask)


def _solutions(K: int = 2) -> Solutions:
    rng = np.random.default_rng(1)
    c = np.array([0, 0, 2, 2, 2])
    n = len(c)
    e = Solutions.empty(n, K)
    return e._replace(
        c=c,
        j=np.array([3, 4, 0, 1, 5]),
        q=rng.random((n, 4)),
        w=rng.random((n, K, 2)) * 0.01,
        objective=rng.random(n),
        solver_objective=rng.random(n),
        constraint=rng.random(n),
        status=np.array([0, 1, 0, 3, 0]),
        start_kind=np.array([0, 1, 2, 3, 4]),
        penetration=rng.random(n),
        n_outside=np.array([0, 2, 0, 0, 1]),
        n_past_end=np.array([0, 0, 1, 0, 0]),
    )


def test_solutions_round_trip_through_their_grids():
    sol, K, rows = _solutions(), 2, slice(0, 3)
    centerline = np.cumsum(np.ones((8, 3)), axis=0)
    grids = sol.to_grids(_batch(3, K), centerline, rows, J=3)
    assert list(grids) == list(GRID_FIELDS)  # the file order of results.zarr and trajectories.npz
    for name, col in GRID_FIELDS.items():
        assert str(grids[name].dtype) == col.dtype and grids[name].shape[:2] == (3, 3), name
    assert not grids["valid"][1].any() and np.isnan(grids["objective"][1]).all()  # configuration 1: no problem
    back = Solutions.from_grids(grids, rows)
    for f, a, b in zip(Solutions._fields, sol.stored(), back):
        np.testing.assert_array_equal(a, b, err_msg=f)
        assert a.dtype == b.dtype, f


def test_a_grid_an_older_store_lacks_reads_as_its_fill():
    sol = _solutions()
    grids = sol.to_grids(_batch(3, 2), np.cumsum(np.ones((8, 3)), axis=0), slice(0, 3), J=3)
    del grids["n_past_end"]
    back = Solutions.from_grids(grids, slice(0, 3))
    assert back.n_past_end.dtype == np.int64 and not back.n_past_end.any()


def test_solutions_slice_where_concat():
    sol = _solutions()
    a, b = sol.slice(np.arange(2)), sol.slice(np.arange(2, 5))
    joined = Solutions.concat([a, b], 2)
    for x, y in zip(joined, sol):
        np.testing.assert_array_equal(x, y)
    empty = Solutions.concat([], 3)
    assert empty.w.shape == (0, 3, 2) and empty.c.dtype == np.int64
    pick = np.array([True, False])
    mixed = a.where(pick, b.slice(np.arange(2)))
    np.testing.assert_array_equal(mixed.q[0], b.q[0])
    np.testing.assert_array_equal(mixed.q[1], a.q[1])


def test_block_record_is_json_and_pickle_safe():
    r = BlockRecord(lanes=5, problems=2, lane_status_counts={"0": 5}, timings_s={"fit": 0.5})
    assert pickle.loads(pickle.dumps(r)) == r  # a Dask task returns it
    assert "chunks" not in r.to_json()
    assert BlockRecord.from_json(r._replace(chunks={"a/c/0": None}).to_json()).chunks == {"a/c/0": None}
    assert BlockRecord.from_json({"lanes": 0}) == BlockRecord()  # a short patient's, an older marker
    assert BlockRecord.from_json([1, 2]).chunks is None  # a damaged marker: no checksums, solved again


def test_design_space_pads_is_typed():
    from jaxcath.config import load_config
    from jaxcath.study.stages import SpacePads, design_space_pads

    pads = design_space_pads(load_config(None, []))
    assert isinstance(pads, SpacePads) and pads.C % 64 == 0 and pads.P > 0 and pads.V > pads.R > 0


def test_atomic_path_replaces_or_leaves_the_old_file(tmp_path):
    target = tmp_path / "a.csv"
    write_bytes_atomic(target, b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".csv" and tmp.name.startswith(".a.csv.")  # a writer may pick the format by suffix
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]
    with atomic_path(target, durable=False) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


def test_timed_sets_the_seconds_also_on_failure():
    timings = {"fit": 99.0}
    with timed(timings, "fit"):
        time.sleep(0.01)
    assert 0.005 < timings["fit"] < 5
    with pytest.raises(ValueError), timed(timings, "score"):
        raise ValueError
    assert "score" in timings
