"""Large sweeps (issue 14): results streamed block by block into results.zarr, exactly-once
resume after SIGKILL at any stage, a mismatched resume refused, and a Dask cohort equal to
the serial one, byte for byte."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_OVERRIDES

from jaxcath import cli
from jaxcath.output.store import tree_hash

pytestmark = pytest.mark.slow  # sweeps in child processes killed and resumed, Dask clusters

ROOT = Path(__file__).resolve().parents[1]
#: Four configurations in blocks of one: four blocks, so a kill can land between any two.
NAMES = "vmif-20,mmvif-40-10,mvmif-20-10,vmif-10"
BASE = [o for o in SMALL_OVERRIDES if not o.startswith("design.only=")] + [
    f"design.only={NAMES}",
    "output.block_configs=1",
]


def _cmd(root: Path, run_id: str, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "jaxcath.cli",
        "sweep",
        *BASE,
        f"output.root={root}",
        f"output.run_id={run_id}",
        *extra,
    ]


def _run(root, run_id, *extra):
    return subprocess.run(_cmd(root, run_id, *extra), capture_output=True, text=True, cwd=ROOT, timeout=600)


def _results(folder: Path) -> dict:
    return {
        "scores": (folder / "scores.csv").read_bytes(),
        "npz": (folder / "trajectories.npz").read_bytes(),
        "zarr": tree_hash(folder / "results.zarr"),
    }


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream")
    p = _run(root, "full")
    assert p.returncode == 0, p.stderr
    return root, _results(root / "full")


def _kill_when(root: Path, run_id: str, ready, *extra) -> None:
    """Start the sweep, SIGKILL it as soon as ``ready(staging)`` holds."""
    proc = subprocess.Popen(_cmd(root, run_id, *extra), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    staging = root / f".tmp-{run_id}"
    try:
        t0 = time.time()
        while not ready(staging):
            assert proc.poll() is None, "the sweep ended before the kill point"
            assert time.time() - t0 < 300
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()


@pytest.mark.parametrize(
    "point, ready, at_least",
    [
        ("fit", lambda s: (s / ".resume" / "block-0.json").exists(), 1),
        ("write", lambda s: (s / "scores.csv").exists(), 4),
    ],
)
def test_killed_at_any_stage_resumes_to_the_same_bytes(uninterrupted, point, ready, at_least):
    """SIGKILL while block 2 is fitted, or while the folder is written: the same command
    finishes from the kept blocks, byte for byte. (A kill before the first block: the next run
    removes the leftover and starts afresh, tests/test_robustness.py.)"""
    root, want = uninterrupted
    run_id = f"k-{point}"
    # figures on in the write case: they take seconds after scores.csv, a wide window for the kill
    extra = ("output.figures=true",) if point == "write" else ()
    _kill_when(root, run_id, ready, *extra)
    assert not (root / run_id).exists()  # complete or absent
    p = _run(root, run_id, *extra)
    assert p.returncode == 0, p.stderr
    folder = root / run_id
    assert _results(folder) == want
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["blocks"] == 4 and at_least <= manifest["blocks_resumed"] <= 4
    assert f"resumed: {manifest['blocks_resumed']} of 4 blocks" in p.stdout
    assert not (folder / ".resume").exists() and not (root / f".tmp-{run_id}").exists()  # state cleaned up


def test_a_different_config_under_the_same_run_id_is_refused(small_run, tmp_path, monkeypatch):
    import jaxcath.output.rundir

    def stop(*a, **k):  # the sweep's blocks are done; stop while the folder is written
        os.kill(os.getpid(), signal.SIGTERM)

    args = ["sweep", *SMALL_OVERRIDES, f"output.root={tmp_path}", "output.run_id=m"]
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        monkeypatch.setattr(jaxcath.output.rundir, "write_scores", stop)
        assert cli.main(args) == 143
        monkeypatch.undo()
        kept = tmp_path / ".tmp-m" / ".resume" / "block-0.json"
        assert kept.is_file()
        err.seek(0)
        err.truncate(0)
        assert cli.main([*args, "fit.iterations=4"]) == 2
        lines = err.getvalue().strip().splitlines()
        refusal = [line for line in lines if line.startswith("jaxcath: error:")]
        assert len(refusal) == 1 and "different configuration" in refusal[0] and "output.run_id" in refusal[0]
        assert "Traceback" not in err.getvalue() and kept.is_file()  # the finished block is kept
        assert cli.main(args) == 0  # the same command resumes it
    assert (tmp_path / "m" / "scores.csv").read_bytes() == (small_run.folder / "scores.csv").read_bytes()


def test_block_size_does_not_change_a_bit(small_run, tmp_path):
    """Blocks are independent: one block of every configuration or one block each give the
    same arrays (what makes a resumed or distributed sweep equal an uninterrupted one)."""
    from jaxcath.config import load_config
    from jaxcath.study.sweep import run_sweep

    a = run_sweep(load_config(None, [*SMALL_OVERRIDES, "output.block_configs=1"]))
    b = small_run.result
    assert a.blocks == 3 and b.blocks == 1
    for f in ("c", "j", "q", "w", "objective", "penetration", "n_outside", "status", "start_kind"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(a.scores.score, b.scores.score)


def test_the_store_is_plain_zarr_and_load_run_gives_the_sweep_back(small_run):
    """results.zarr opens with zarr alone (documented layout); load_run rebuilds the result,
    scores to the bit, and recomputes catheter points equal to the stored ones."""
    import zarr

    from jaxcath.output.load import load_run

    g = zarr.open_group(small_run.folder / "results.zarr", mode="r")
    r = small_run.result
    assert list(g.attrs["names"]) == list(r.batch.names)
    assert g["penetration"].shape[0] == len(r.batch.names) and g["bending_vector"].shape[2:] == (2, 2)
    npz = np.load(small_run.folder / "trajectories.npz", allow_pickle=False)
    for k in ("penetration", "quaternion", "bending_vector", "status", "valid"):
        np.testing.assert_array_equal(g[k][...], npz[k], err_msg=k)
    back = load_run(small_run.folder)
    np.testing.assert_array_equal(back.scores.score, r.scores.score)
    np.testing.assert_array_equal(back.scores.rank, r.scores.rank)
    np.testing.assert_array_equal(back.w, r.w)
    idx = np.arange(0, r.n_problems, 17)
    pts = back.catheter_points(idx)
    want = npz["points"][back.c[idx], np.concatenate([np.arange(n) for n in np.bincount(back.c)])[idx]]
    np.testing.assert_allclose(pts, want, atol=1e-5, equal_nan=True)  # centre line re-read at 1 um


def test_a_sweep_killed_then_resumed_on_dask_gives_the_same_bytes(uninterrupted):
    """A sweep SIGKILLed after its first block, then the same command with ``--cluster local:2``:
    the finished blocks are read back, the rest are solved by two worker processes, and the
    folder's results equal the uninterrupted serial run's, byte for byte."""
    pytest.importorskip("distributed")
    root, want = uninterrupted
    _kill_when(root, "dask", lambda s: (s / ".resume" / "block-0.json").exists())
    p = _run(root, "dask", "--cluster", "local:2")
    assert p.returncode == 0, p.stderr
    assert "as tasks on 2 Dask workers" in p.stdout and "resumed:" in p.stdout
    assert _results(root / "dask") == want
    m = json.loads((root / "dask" / "manifest.json").read_text())
    assert 1 <= m["blocks_resumed"] < m["blocks"] == 4
    assert not (root / "dask" / ".resume").exists()


def test_dask_cohort_equals_the_serial_one(tmp_path):
    """A 2-worker LocalCluster and the serial cohort give byte-identical cohort.csv and patient
    results."""
    pytest.importorskip("distributed")
    args = [
        "cohort",
        "design.only=vmif-10,mvmif-20-10",
        *[o for o in SMALL_OVERRIDES if not o.startswith("design.only=")],
        f"output.root={tmp_path}",
        "output.figures=false",
    ]
    pats = ["--patients", "builtin:0", "builtin:1"]
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        assert cli.main([*args, "output.run_id=serial", *pats]) == 0, err.getvalue()
        assert cli.main([*args, "output.run_id=dask", *pats, "--cluster", "local:2"]) == 0, err.getvalue()
    assert "as tasks on local:2 (2 workers)" in out.getvalue()
    a, b = tmp_path / "serial", tmp_path / "dask"
    assert (a / "cohort.csv").read_bytes() == (b / "cohort.csv").read_bytes()
    for p in ("builtin-0", "builtin-1"):
        assert (a / p / "scores.csv").read_bytes() == (b / p / "scores.csv").read_bytes()
        assert tree_hash(a / p / "results.zarr") == tree_hash(b / p / "results.zarr")
    assert json.loads((b / "cohort.json").read_text())["cluster"] == "local:2"


def test_a_killed_cohort_resumes_its_finished_patients(tmp_path):
    """SIGKILL after the first patient: the rerun does not redo it and writes the same table."""
    args = [
        sys.executable,
        "-m",
        "jaxcath.cli",
        "cohort",
        "design.only=vmif-10",
        *[o for o in SMALL_OVERRIDES if not o.startswith("design.only=")],
        f"output.root={tmp_path}",
        "output.figures=false",
    ]
    pats = ["--patients", "builtin:0", "builtin:1"]
    full = subprocess.run([*args, "output.run_id=full", *pats], capture_output=True, text=True, cwd=ROOT)
    assert full.returncode == 0, full.stderr
    proc = subprocess.Popen(
        [*args, "output.run_id=k", *pats], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    marker = tmp_path / ".tmp-k" / ".resume" / "block-patient-builtin-0.json"
    t0 = time.time()
    while not marker.exists():
        assert proc.poll() is None and time.time() - t0 < 300
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    again = subprocess.run([*args, "output.run_id=k", *pats], capture_output=True, text=True, cwd=ROOT)
    assert again.returncode == 0, again.stderr
    assert "patients finished before, resumed" in again.stdout
    assert "patient 1 of 2" not in again.stdout and "patient 2 of 2" in again.stdout
    assert (tmp_path / "k" / "cohort.csv").read_bytes() == (tmp_path / "full" / "cohort.csv").read_bytes()


def test_a_large_run_without_trajectories_still_exports(small_run, tmp_path, capsys):
    """output.trajectories=no (what a sweep past 50,000 problems gets by default): no npz, and
    jaxcath export poses the catheter from results.zarr, equal to the npz run's export."""
    import trimesh

    args = [
        *SMALL_OVERRIDES,
        f"output.root={tmp_path}",
        "output.run_id=z",
        "output.trajectories=no",
        "output.figures=false",
    ]
    assert cli.main(["sweep", *args]) == 0
    assert not (tmp_path / "z" / "trajectories.npz").exists() and (tmp_path / "z" / "results.zarr").is_dir()
    for run, out in ((tmp_path / "z", tmp_path / "a.ply"), (small_run.folder, tmp_path / "b.ply")):
        assert cli.main(["export", str(run), "--name", "mvmif-20-10", "--position", "2", "-o", str(out)]) == 0
    capsys.readouterr()
    a, b = (trimesh.load(tmp_path / f, process=False) for f in ("a.ply", "b.ply"))
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-4)  # the centre line is re-read at 1 um
    (tmp_path / "z" / "results.zarr" / "penetration" / "zarr.json").write_text("{}")  # damaged
    assert (
        cli.main(
            ["export", str(tmp_path / "z"), "--name", "mvmif-20-10", "--position", "2", "-o", str(tmp_path / "c.ply")]
        )
        == 2
    )
    assert "checksum" in capsys.readouterr().err and not (tmp_path / "c.ply").exists()


def test_a_resumed_cohort_keeps_its_patients_when_the_list_changes(small_run, tmp_path):
    """Interrupted after two patients, resumed with one of them replaced: the kept patient is
    not recomputed (the same bytes), the dropped one leaves no trace, the new one is solved."""
    from jaxcath.commands.cohort_run import run_cohort_folder
    from jaxcath.config import load_config
    from jaxcath.output.staging import claim_run_folder

    cfg = load_config(None, [*SMALL_OVERRIDES, "output.figures=false"])
    lines = []
    first = claim_run_folder(tmp_path, "c", resumable=True)
    run_cohort_folder(cfg, ["builtin:0", "builtin:1"], first, log=lines.append)
    kept = tree_hash(first.staging / "builtin-0" / "results.zarr")
    first.discard()  # as an interruption after both patients would
    assert first.kept and (tmp_path / ".tmp-c" / "builtin-1").is_dir()
    again = claim_run_folder(tmp_path, "c", resumable=True)
    assert again.resumed
    lines.clear()
    results = run_cohort_folder(cfg, ["builtin:0", "builtin:2"], again, log=lines.append)
    assert any("1 of 2 patients finished before" in line for line in lines)
    assert not any("builtin-0" in line and "patient" in line for line in lines if "of 2:" in line)
    folder = again.commit()
    assert sorted(p.name for p in folder.iterdir()) == ["builtin-0", "builtin-2", "cohort.csv", "cohort.json"]
    assert tree_hash(folder / "builtin-0" / "results.zarr") == kept
    assert [r.aorta.name for r in results] == ["builtin-0", "builtin-2"]
    header = (folder / "cohort.csv").read_text().splitlines()[0]
    assert "score_builtin-2" in header and "builtin-1" not in header


def test_a_large_cohort_keeps_solutions_not_points():
    """``output.trajectories=auto`` counts a cohort's problems: the paper's 7,793 problems keep
    every point alone, not as one of 7 patients (54,551 problems); ``yes`` and ``no`` are kept."""
    from types import SimpleNamespace

    from jaxcath.output.rundir import keeps_trajectories

    r = lambda mode: SimpleNamespace(cfg=SimpleNamespace(output=SimpleNamespace(trajectories=mode)), n_problems=7793)
    assert keeps_trajectories(r("auto")) and keeps_trajectories(r("auto"), patients=6)
    assert not keeps_trajectories(r("auto"), patients=7)
    assert keeps_trajectories(r("yes"), patients=100) and not keeps_trajectories(r("no"))


def test_a_cohort_patient_solved_for_another_config_restarts(tmp_path):
    """A patient's partial folder whose blocks were solved under another fingerprint (its spec,
    or the cohort's resolved settings, changed) is emptied and solved afresh, not refused."""
    from jaxcath.commands.cohort_run import run_patient
    from jaxcath.config import load_config

    stage = tmp_path / ".tmp-builtin-0"
    (stage / ".resume").mkdir(parents=True)
    (stage / ".resume" / "state.json").write_text(json.dumps({"fingerprint": "another"}))
    (stage / ".resume" / "block-0.json").write_text("{}")
    cfg = load_config(None, [*BASE, "design.only=vmif-10", "output.figures=false"])
    assert run_patient(cfg, "builtin:0", "builtin-0", tmp_path) == "builtin-0"
    m = json.loads((tmp_path / "builtin-0" / "manifest.json").read_text())
    assert m["blocks_resumed"] == 0 and m["blocks"] == 1 and not stage.exists()


def test_a_large_cohort_resolves_its_size_classes():
    """``fit.size_classes=0`` is resolved for the whole cohort: 3 classes from 1,000
    configuration-patient pairs (10 patients of the paper's 110 configurations), 1 below."""
    from jaxcath.config import load_config
    from jaxcath.study.cohort import cohort_config

    cfg = load_config(None, [])
    assert cohort_config(cfg, 9).fit.size_classes == 1 and cohort_config(cfg, 10).fit.size_classes == 3
    assert cohort_config(load_config(None, ["fit.size_classes=2"]), 100).fit.size_classes == 2


def test_a_resumed_cohort_redoes_patients_solved_with_other_size_classes(tmp_path):
    """A finished patient counts only when its spec and its size classes are the cohort's now:
    a cohort that grew past 1,000 configuration-patient pairs solves its earlier patients
    again with the new classes, so every patient of its table was solved alike."""
    from jaxcath.commands.cohort_run import _drop_other_patients, _finished, _record
    from jaxcath.config import load_config
    from jaxcath.output.store import RunState

    state = RunState(tmp_path, {"fingerprint": "f"})
    state.start()
    (tmp_path / "builtin-0").mkdir()
    (tmp_path / "builtin-0" / "manifest.json").write_text("{}")
    state.mark("patient-builtin-0", _record("builtin-0", "builtin:0", load_config(None, []).fit))  # size_classes 0
    assert _finished(tmp_path, state, "builtin-0", ("builtin:0", 0))
    assert not _finished(tmp_path, state, "builtin-0", ("builtin:0", 3))
    _drop_other_patients(tmp_path, {"builtin-0": ("builtin:0", 3)}, state)
    assert not (tmp_path / "builtin-0").exists() and state.done("patient-builtin-0") is None


def test_a_dask_worker_that_cannot_see_the_run_folder_says_so(tmp_path):
    """A block task on a worker whose file system lacks the run folder (the driver's store) is
    one line naming the folder, not a store of its own somewhere else."""
    from jaxcath.anatomy.builtin import builtin_aorta
    from jaxcath.commands.sweep import solve_block_task
    from jaxcath.config import load_config
    from jaxcath.errors import JaxcathError

    with pytest.raises(JaxcathError, match="not visible from this Dask worker"):
        solve_block_task(load_config(None, list(BASE)), builtin_aorta(), str(tmp_path / "elsewhere"), 0)
    assert not (tmp_path / "elsewhere").exists()


def test_a_damaged_finished_block_is_solved_again(uninterrupted):
    """Issue 22, findings 1-2: SIGKILL after two blocks, then one finished block's chunk deleted
    and another's truncated to 0 bytes (what a power cut can leave: the marker was fsynced, the
    chunks were not). The same command checks every finished block against its marker's
    checksums, says which it solves again, and ends byte-identical to the uninterrupted run
    (it used to read Zarr's fill values back as results, or stop on a zstd traceback for good)."""
    root, want = uninterrupted
    _kill_when(root, "damaged", lambda s: (s / ".resume" / "block-1.json").exists())
    store = root / ".tmp-damaged" / "results.zarr"
    (store / "valid" / "c" / "0" / "0").unlink()
    (store / "penetration" / "c" / "1" / "0").write_bytes(b"")
    p = _run(root, "damaged")
    assert p.returncode == 0, p.stderr
    assert _results(root / "damaged") == want
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("resume:")]
    assert len(line) == 1 and "blocks 0, 1" in line[0] and "valid/c/0/0 is missing" in line[0], p.stdout
    m = json.loads((root / "damaged" / "manifest.json").read_text())
    assert m["blocks_recomputed"] == [0, 1] and m["blocks_resumed"] <= 2


def _toy_store(folder: Path, blocks: int = 3):
    """A store of ``blocks`` one-configuration blocks written with made-up values (no solving)."""
    from jaxcath.fit.solution import GRID_FIELDS, trailing_shape
    from jaxcath.output.store import ResultStore
    from jaxcath.study.blocks import BlockRecord

    store = ResultStore(folder, "fp", [f"c{k}" for k in range(blocks)], 3, 2, 1)
    rng = np.random.default_rng(0)
    for k in range(blocks):
        grids = {
            n: (rng.random((1, 3) + trailing_shape(col.kind, 2)) * 9).astype(col.dtype)
            for n, col in GRID_FIELDS.items()
        }
        grids["n_outside"][:] = 0  # all fill values: Zarr writes no chunk file, recorded as None
        store.write_block(k, grids, BlockRecord(lanes=1))
    return store


def test_every_finished_block_is_checked_against_its_checksums(tmp_path):
    """Each way a finished block's data can differ from what its marker recorded is found, that
    block alone loses its marker (so it is solved again), and the store's metadata is rewritten."""
    from jaxcath.output.store import ResultStore

    _toy_store(tmp_path, 6)
    z = tmp_path / "results.zarr"
    marker = json.loads((tmp_path / ".resume" / "block-0.json").read_text())
    assert marker["chunks"]["n_outside/c/0/0"] is None and len(marker["chunks"]["valid/c/0/0"]) == 64
    (z / "valid" / "c" / "0" / "0").unlink()  # missing
    (z / "penetration" / "c" / "1" / "0").write_bytes(b"")  # empty
    f = z / "quaternion" / "c" / "2" / "0" / "0"
    data = bytearray(f.read_bytes())
    data[-1] ^= 1
    f.write_bytes(bytes(data))  # changed bytes, same size (may not even decode)
    (z / "n_outside" / "c" / "3").mkdir(parents=True)
    (z / "n_outside" / "c" / "3" / "0").write_bytes(b"\0" * 8)  # a chunk that was all fill values
    old = tmp_path / ".resume" / "block-4.json"
    old.write_text(json.dumps({k: v for k, v in json.loads(old.read_text()).items() if k != "chunks"}))
    (z / "penetration" / "zarr.json").write_text("{}")  # damaged metadata: rewritten, not trusted
    store = ResultStore(tmp_path, "fp", [f"c{k}" for k in range(6)], 3, 2, 1)
    bad = store.verify_finished()
    assert sorted(bad) == [0, 1, 2, 3, 4], bad
    assert "valid/c/0/0 is missing" in bad[0] and "is empty" in bad[1] and "changed" in bad[2]
    assert "appeared" in bad[3] and "no checksums" in bad[4]
    assert [store.done(k) is None for k in range(6)] == [True] * 5 + [False]
    assert np.isfinite(store.read_block(5)["penetration"]).all()  # metadata repaired, block 5 kept


def test_a_full_disk_while_a_block_is_written(tmp_path, monkeypatch):
    """ENOSPC while a block's marker is written: one line (a WriteError), no temporary file, the
    block not marked, the finished one kept."""
    import errno

    from jaxcath.errors import WriteError
    from jaxcath.study.blocks import BlockRecord

    store = _toy_store(tmp_path, 1)
    grids = store.read_block(0)

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    store.n_blocks = 2  # pretend a second block follows
    store.rows = lambda k: slice(0, 1)
    with pytest.raises(WriteError, match="no space left on device") as exc:
        store.write_block(1, grids, BlockRecord(lanes=1))
    assert "\n" not in str(exc.value) and "finished blocks are kept" in str(exc.value)
    assert store.done(1) is None and store.done(0) is not None
    assert not [p for p in tmp_path.rglob("*") if ".part" in p.name]  # runtime.atomic_path's temporary names


def test_a_full_small_disk_is_one_line_and_the_same_command_resumes(uninterrupted, tmp_path):
    """Issue 22, finding 4 on a real file system: output.root on a 3 MB tmpfs. The four blocks
    fit, the folder (a 3.5 MB aorta.ply) does not: one line naming the folder and the space the
    run needs, exit status 2, nothing half-written left, the blocks kept; with the space grown,
    the same command finishes it, byte-identical to the uninterrupted run."""
    import shutil

    root, want = uninterrupted
    mnt = tmp_path / "disk"
    mnt.mkdir()
    mount = (
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True, text=True)
        if shutil.which("mount")
        else None
    )
    if mount is None or mount.returncode != 0:
        pytest.skip(
            "cannot mount a tmpfs here (needs root and mount); "
            "test_robustness.py::test_a_full_disk_while_writing_is_one_line_and_resumes injects ENOSPC"
        )
    try:
        p = _run(mnt, "d", "output.figures=false")
        lines = [ln for ln in p.stderr.splitlines() if ln.startswith("jaxcath:")]
        assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
        assert all(w in lines[0] for w in ("no space left on device", f"{mnt}/.tmp-d", " MB", "run_id=d resumes"))
        staging = mnt / ".tmp-d"
        assert sorted(os.listdir(staging)) == [".resume", "results.zarr"]
        assert not [f for f in staging.rglob("*") if f.name.endswith((".part", ".partial"))]
        subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
        p = _run(mnt, "d", "output.figures=false")
        assert p.returncode == 0, p.stderr
        assert "resumed: 4 of 4 blocks" in p.stdout and _results(mnt / "d") == want
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_resume_on_a_changed_anatomy_says_the_anatomy_changed(tmp_path):
    """Issue 22, finding 9: the same command on a changed mesh cannot resume, so the refusal
    must not advise rerunning it; it names the anatomy (and a changed configuration as such)."""
    from jaxcath.errors import JaxcathError
    from jaxcath.output.store import ResultStore

    names = ["vmif-10", "vmif-20"]
    ResultStore(tmp_path, "fingerprint-1", names, 3, 1, 1, anatomy="mesh-1")
    with pytest.raises(JaxcathError, match="another anatomy") as e:
        ResultStore(tmp_path, "fingerprint-2", names, 3, 1, 1, anatomy="mesh-2")
    assert "same command" not in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(JaxcathError, match="different configuration; rerun it with the command and configuration"):
        ResultStore(tmp_path, "fingerprint-3", names, 3, 1, 1, anatomy="mesh-1")
    ResultStore(tmp_path, "fingerprint-1", names, 3, 1, 1, anatomy="mesh-1")  # the same run resumes
