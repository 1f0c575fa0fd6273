"""Nothing lost, nothing silently wrong (issue 10): run folders that cannot collide, signals,
SIGKILL leftovers, status-aware scores, inputs checked before the work, exports that check
what they read, a self-repairing compile cache.

Each failure the issue lists is reproduced here: concurrent runs with real processes, SIGTERM
and SIGHUP at several stages (in process, by a stage that signals its own process, and once
from outside), a real SIGKILL.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_OVERRIDES
from helpers import run_cli

from jaxcath import cli
from jaxcath.errors import JaxcathError
from jaxcath.output.staging import STAGING_PREFIX, claim_run_folder, new_run_id

JAXCATH = Path(sys.executable).parent / "jaxcath"
REPO = Path(__file__).resolve().parents[1]


def _one_line_error(rc, out, err, *fragments):
    assert rc == 2, (rc, err)
    assert err.count("\n") == 1 and err.startswith("jaxcath: error: "), err
    assert "Traceback" not in err
    for f in fragments:
        assert f in err, (f, err)


def _nothing_under(root: Path) -> None:
    assert not root.exists() or list(root.iterdir()) == [], list(root.iterdir())


# ----------------------------------------------------------------------------- claims


def test_claim_is_exclusive_and_commit_never_replaces(tmp_path):
    a = claim_run_folder(tmp_path, "x")
    assert a.staging == tmp_path / f"{STAGING_PREFIX}x" and a.staging.is_dir()
    with pytest.raises(JaxcathError, match=r"output.run_id: another jaxcath run \(pid \d+"):
        claim_run_folder(tmp_path, "x")  # a live claim (this process holds its lock)
    (a.staging / "f").write_text("a")
    assert a.commit() == tmp_path / "x" and (tmp_path / "x" / "f").read_text() == "a"
    assert not (tmp_path / "x" / ".owner").exists() and not a.staging.exists()
    with pytest.raises(JaxcathError, match="already exists"):
        claim_run_folder(tmp_path, "x")
    # something else made the final folder while we were writing: we never replace it
    b = claim_run_folder(tmp_path, "y")
    (tmp_path / "y").mkdir()
    with pytest.raises(JaxcathError, match="appeared while this run was writing"):
        b.commit()
    assert not b.staging.exists() and list((tmp_path / "y").iterdir()) == []


def test_generated_ids_are_unique_per_process(tmp_path):
    ids = {new_run_id() for _ in range(200)}
    assert len(ids) == 200
    a, b = claim_run_folder(tmp_path), claim_run_folder(tmp_path)
    assert a.run_id != b.run_id
    a.discard(), b.discard()
    assert list(tmp_path.iterdir()) == []


def test_symlink_in_place_of_the_run_folder(tmp_path, no_compile):
    root = tmp_path / "out"
    root.mkdir()
    (root / "x").symlink_to(tmp_path / "elsewhere")
    rc, out, err = run_cli(["sweep", f"output.root={root}", "output.run_id=x"])
    _one_line_error(rc, out, err, "output.run_id", "symbolic link")
    assert sorted(p.name for p in root.iterdir()) == ["x"] and not (tmp_path / "elsewhere").exists()


def _sweep_cmd(root: Path, *extra: str) -> list[str]:
    return [str(JAXCATH), "sweep", *SMALL_OVERRIDES, f"output.root={root}", "output.figures=false", *extra]


@pytest.mark.slow
def test_concurrent_runs_with_one_explicit_id(tmp_path):
    """Two real processes ask for the same run id: one wins, the other stops at once with one
    line (before computing), and the folder holds the winner's own config and scores."""
    root = tmp_path / "out"
    procs = {
        alpha: subprocess.Popen(
            _sweep_cmd(root, "output.run_id=same", f"score.alpha={alpha}"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for alpha in ("0.7", "0.2")
    }
    res = {a: (p.wait(timeout=300), *p.communicate()) for a, p in procs.items()}
    codes = sorted(r[0] for r in res.values())
    assert codes == [0, 2], res
    win = next(a for a, r in res.items() if r[0] == 0)
    lose = next(a for a, r in res.items() if r[0] == 2)
    assert res[lose][2].count("\n") == 1 and "output.run_id" in res[lose][2] and "Traceback" not in res[lose][2]
    assert f"run folder: {root / 'same'}" in res[win][1]
    assert f"alpha = {win}" in (root / "same" / "config.toml").read_text()
    assert sorted(p.name for p in root.iterdir()) == ["same"]


@pytest.mark.slow
def test_concurrent_runs_with_default_ids(tmp_path):
    """Two processes with the default id: two folders, each summary names its own."""
    root = tmp_path / "out"
    procs = {
        alpha: subprocess.Popen(
            _sweep_cmd(root, f"score.alpha={alpha}"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for alpha in ("0.7", "0.2")
    }
    for alpha, p in procs.items():
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        folder = Path(next(ln for ln in out.splitlines() if ln.startswith("run folder: "))[len("run folder: ") :])
        assert f"alpha = {alpha}" in (folder / "config.toml").read_text()
    names = sorted(p.name for p in root.iterdir())
    assert len(names) == 2 and not any(n.startswith(".") for n in names)


# ----------------------------------------------------------------------------- signals


def _self_signal(monkeypatch, module, attr, sig=signal.SIGTERM):
    """Make ``module.attr`` deliver ``sig`` to this process when called (as a signal arriving
    during that stage would), then carry on."""
    original = getattr(module, attr)

    def wrapper(*a, **k):
        os.kill(os.getpid(), sig)
        return original(*a, **k)

    monkeypatch.setattr(module, attr, wrapper)


def _stages():
    import jaxcath.fit
    import jaxcath.output.rundir
    import jaxcath.report.run_figures
    import jaxcath.study.blocks
    import jaxcath.study.sweep

    return {
        "aorta": (jaxcath.study.sweep, "load_aorta"),
        "compile": (jaxcath.fit.LaneSolver, "compile"),
        "fit": (jaxcath.fit.LaneSolver, "solve"),
        "penetration": (jaxcath.study.blocks, "penetrate"),
        "writing": (jaxcath.output.rundir, "trajectory_arrays"),
        "figures": (jaxcath.report.run_figures, "make_figures"),
    }


@pytest.mark.parametrize("stage", ["aorta", "compile", "fit", "penetration", "writing", "figures"])
def test_sigterm_at_each_stage_leaves_nothing(small_run, tmp_path, monkeypatch, stage):
    module, attr = _stages()[stage]
    _self_signal(monkeypatch, module, attr)
    root = tmp_path / "out"
    rc, out, err = run_cli(["sweep", *SMALL_OVERRIDES, f"output.root={root}", "output.run_id=t"])
    assert rc == 143, err
    assert err.strip().splitlines()[-1] == "jaxcath: terminated (SIGTERM); no run folder was written"
    assert "Traceback" not in err
    if stage in ("writing", "figures"):  # after the sweep's one block: kept to resume, not a run folder
        assert [p.name for p in root.iterdir()] == [f"{STAGING_PREFIX}t"]
        assert (root / f"{STAGING_PREFIX}t" / ".resume" / "block-0.json").is_file()
        assert "output.run_id=t resumes it" in err
        monkeypatch.undo()
        rc, out, err = run_cli(["sweep", *SMALL_OVERRIDES, f"output.root={root}", "output.run_id=t"])
        assert rc == 0 and "resumed: 1 of 1 blocks" in out, err
        assert [p.name for p in root.iterdir()] == ["t"]
    else:
        _nothing_under(root)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored after main


def test_sighup_is_handled_like_sigterm(small_run, tmp_path, monkeypatch):
    import jaxcath.fit

    _self_signal(monkeypatch, jaxcath.fit.LaneSolver, "solve", signal.SIGHUP)
    root = tmp_path / "out"
    rc, out, err = run_cli(["sweep", *SMALL_OVERRIDES, f"output.root={root}"])
    assert rc == 129 and "terminated (SIGHUP)" in err
    _nothing_under(root)


@pytest.mark.slow
def test_sigterm_from_outside(tmp_path):
    """A real SIGTERM from another process while the sweep runs: exit 143, one line, nothing left."""
    root = tmp_path / "out"
    p = subprocess.Popen(_sweep_cmd(root, "output.run_id=t"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (root / f"{STAGING_PREFIX}t").exists():
        time.sleep(0.05)
    assert (root / f"{STAGING_PREFIX}t").exists(), "the run never claimed its folder"
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=300)
    if p.returncode == 0:  # it finished first: then the folder must be complete
        assert (root / "t" / "manifest.json").is_file()
    else:
        assert p.returncode == 143, err
        assert err.strip().splitlines()[-1] == "jaxcath: terminated (SIGTERM); no run folder was written"
        _nothing_under(root)


@pytest.mark.slow
def test_sigkill_leftover_is_cleaned_by_the_next_run_and_refused_by_export(tmp_path, capsys):
    root = tmp_path / "out"
    code = textwrap.dedent(f"""
        import os, signal
        from jaxcath.output.staging import claim_run_folder
        f = claim_run_folder({str(root)!r}, "killed")
        (f.staging / "trajectories.npz").write_bytes(b"PK-truncated")
        (f.staging / "config.toml").write_text("[design]\\n")
        (f.staging / "manifest.json").write_text("{{}}")
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == -signal.SIGKILL
    leftover = root / f"{STAGING_PREFIX}killed"
    assert leftover.is_dir()
    rc = cli.main(["export", str(leftover), "--name", "vmif-20", "--position", "0", "-o", str(tmp_path / "c.ply")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "interrupted run" in err and not (tmp_path / "c.ply").exists()
    # the next run under the same root removes it (its owner is gone), and the id is free again
    f = claim_run_folder(root, "killed")
    assert f.staging.is_dir() and sorted(p.name for p in f.staging.iterdir()) == [".owner"]
    f.discard()
    assert list(root.iterdir()) == []


@pytest.mark.slow
def test_a_live_claim_is_never_taken_as_stale(tmp_path):
    code = textwrap.dedent(f"""
        import sys, time
        from jaxcath.output.staging import claim_run_folder
        f = claim_run_folder({str(tmp_path)!r}, "live")
        print("claimed", flush=True)
        sys.stdin.readline()
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "claimed"
        staging = tmp_path / f"{STAGING_PREFIX}live"
        os.utime(staging, (time.time() - 3600, time.time() - 3600))  # old, but its owner is alive
        with pytest.raises(JaxcathError, match="another jaxcath run"):
            claim_run_folder(tmp_path, "live")
        assert staging.is_dir()
    finally:
        p.communicate("\n", timeout=30)


# ----------------------------------------------------------------------------- status-aware scores


def test_failed_fits_are_marked_not_ranked(small_run, tmp_path, monkeypatch):
    """Non-finite fits in one configuration: its row says so, it has no rank or score, the
    others keep theirs (normalised without it), and the run exits 3 with one warning line."""
    import jaxcath.fit
    from jaxcath.fit.solution import NON_FINITE

    original = jaxcath.fit.LaneSolver.solve
    target = list(small_run.result.batch.names).index("mmvif-40-10")

    def solve(self, c, j, q0, w0, *a, **k):
        out = original(self, c, j, q0, w0, *a, **k)
        bad = np.asarray(c) == target
        bad &= np.cumsum(bad) <= 12  # some of its lanes, in every pass
        return out._replace(
            status=np.where(bad, NON_FINITE, out.status),
            objective=np.where(bad, np.nan, out.objective),
            solver_objective=np.where(bad, np.nan, out.solver_objective),
        )

    monkeypatch.setattr(jaxcath.fit.LaneSolver, "solve", solve)
    root = tmp_path / "out"
    rc, out, err = run_cli(["sweep", *SMALL_OVERRIDES, f"output.root={root}", "output.run_id=f"])
    assert rc == 3, err
    assert err.count("\n") == 1 and err.startswith("jaxcath: warning: 1 of 3 configurations (mmvif-40-10)")
    rows = list(csv.DictReader(open(root / "f" / "scores.csv")))
    bad = next(r for r in rows if r["name"] == "mmvif-40-10")
    assert bad["rank"] == "" and bad["score"] == "nan" and int(bad["problems_failed"]) > 0
    assert bad["note"].startswith("not ranked:") and rows[-1] is bad  # listed after every ranked row
    good = [r for r in rows if r is not bad]
    assert [int(r["rank"]) for r in good] == [1, 2] and all(r["problems_failed"] == "0" for r in good)
    assert max(float(r["score"]) for r in good) <= small_run.result.cfg.score.alpha + small_run.result.cfg.score.beta
    man = json.loads((root / "f" / "manifest.json").read_text())
    assert man["configurations_unranked"] == 1 and "not ranked" in man["trust"]


def test_score_configurations_keeps_failed_out_of_the_normalisers():
    from jaxcath.study.score import score_configurations

    class B:
        actuator_length = np.array([[10.0], [20.0], [30.0]])
        actuator_mask = np.ones((3, 1), bool)

    c = np.array([0, 0, 1, 1, 2, 2])
    pen = np.array([1.0, 1.0, 4.0, 0.0, 100.0, 100.0])
    w = np.full((6, 1, 2), 0.01)
    failed = np.array([False, False, False, False, True, False])
    s = score_configurations(B, c, pen, w, 0.5, 0.5, failed)
    assert list(s.ranked) == [True, True, False] and np.isnan(s.score[2])
    assert list(s.problems_failed) == [0, 0, 1]
    # normalised by the ranked configurations only: config 1 has the largest d_p and theta
    assert s.score[1] == pytest.approx(1.0) and list(s.rank) == [1, 2, 3]


# ----------------------------------------------------------------------------- validation before work


BAD_VALUES = [
    ("aorta.seed=-1", ["aorta.seed"]),
    ("aorta.seed=99999999999", ["aorta.seed"]),
    ("aorta.spacing_mm=1000", ["aorta.spacing_mm"]),
    ("aorta.spacing_mm=0.01", ["aorta.spacing_mm"]),
    ("design.point_spacing_mm=0.001", ["design.point_spacing_mm"]),
    ("design.mesh_resolution_mm=100", ["design.mesh_resolution_mm"]),
    ("fit.iterations=100000", ["fit.iterations"]),
    ("fit.chunk_size=0", ["fit.chunk_size"]),
    ("output.top=0", ["output.top"]),
    ("output.root=", ["output.root"]),
    ("limits.memory_gib=-1", ["limits.memory_gib"]),
    ("output.run_id=" + "x" * 300, ["output.run_id", "300 characters"]),
    ("output.run_id=a b", ["output.run_id", "plain folder name"]),
    ("output.run_id=a\nb", ["output.run_id"]),
    ("output.run_id=../up", ["output.run_id"]),
    ("output.run_id=.hidden", ["output.run_id"]),
    ("output.run_id=-dash", ["output.run_id"]),
]


@pytest.mark.parametrize("override,fragments", BAD_VALUES, ids=[o[:40] for o, _ in BAD_VALUES])
def test_bad_value_is_one_line_before_any_work(tmp_path, no_compile, override, fragments):
    root = tmp_path / "out"
    rc, out, err = run_cli(
        ["sweep", f"output.root={root}", override] if not override.startswith("output.root=") else ["sweep", override]
    )
    _one_line_error(rc, out, err, *fragments)
    _nothing_under(root)


def test_unwritable_output_root_fails_before_the_sweep(tmp_path, no_compile):
    rc, out, err = run_cli(["sweep", "output.root=/dev/null/x"])
    _one_line_error(rc, out, err, "output.root", "/dev/null/x")


def test_spacing_against_the_centre_line_length(tmp_path, no_compile):
    import trimesh

    mesh = tmp_path / "tube.stl"
    trimesh.creation.cylinder(radius=12.0, height=120.0, sections=48).export(mesh)
    rc, out, err = run_cli(
        [
            "sweep",
            f"aorta.mesh={mesh}",
            "aorta.start=0,0,-55",
            "aorta.end=0,0,55",
            "aorta.spacing_mm=40",
            f"output.root={tmp_path / 'out'}",
        ]
    )
    _one_line_error(rc, out, err, "aorta.spacing_mm=40", "at least 5")
    _nothing_under(tmp_path / "out")


def test_a_sweep_too_large_for_memory_is_refused_at_once(tmp_path, no_compile):
    root = tmp_path / "out"
    t0 = time.perf_counter()
    rc, out, err = run_cli(["sweep", "design.length_step_mm=0.01", f"output.root={root}"])
    assert time.perf_counter() - t0 < 60  # refused from counts, without enumerating 64 million names
    _one_line_error(rc, out, err, "configurations", "GiB", "design.length_step_mm", "limits.memory_gib")
    _nothing_under(root)
    rc, out, err = run_cli(["sweep", "limits.memory_gib=0.5", f"output.root={root}"])
    _one_line_error(rc, out, err, "limits.memory_gib", "0.5 GiB")


def test_design_only_is_built_from_the_names(no_compile):
    """A fine grid with a few named configurations does not enumerate the whole space."""
    from jaxcath.catheter.design import enumerate_configurations
    from jaxcath.config import load_config
    from jaxcath.study.estimate import count_configurations

    cfg = load_config(None, ["design.length_step_mm=0.01", "design.only=mvmif-20-10,vmif-20.5"])
    t0 = time.perf_counter()
    names = [c.name for c in enumerate_configurations(cfg.components, cfg.design)]
    assert names == ["mvmif-20-10", "vmif-20.5"] and time.perf_counter() - t0 < 5
    assert count_configurations(cfg.components, cfg.design) == 2


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["design.max_actuators=1"],
        ["design.max_actuators=3"],
        ["design.length_step_mm=20", "design.intrusion_limit_mm=100"],
        ["design.min_actuators=2", "design.length_step_mm=5"],
        ["design.intrusion_limit_mm=30"],
    ],
)
def test_configuration_count_equals_the_enumeration(overrides):
    from jaxcath.catheter.design import enumerate_configurations
    from jaxcath.config import load_config
    from jaxcath.study.estimate import count_configurations

    cfg = load_config(None, overrides)
    try:
        n = len(enumerate_configurations(cfg.components, cfg.design))
    except JaxcathError:
        n = 0
    assert count_configurations(cfg.components, cfg.design) == n


def test_estimate_counts_the_problems_of_the_sweep(small_run):
    from jaxcath.study.estimate import estimate_study

    r = small_run.result
    size = estimate_study(r.cfg, [r.aorta.centerline])
    assert size.configurations == r.batch.n_configs and size.problems == r.n_problems
    # the estimate counts the planned lanes; the finish's re-runs of unconverged problems come on top
    assert size.lanes == r.n_problems * r.cfg.fit.lanes_per_problem
    assert size.lanes <= r.n_lanes <= size.lanes + r.cfg.fit.finish_passes * r.n_problems
    line = next(ln for ln in small_run.stdout.splitlines() if ln.startswith("size: "))
    assert f"{r.n_problems:,} problems" in line and "GiB" in line


# ----------------------------------------------------------------------------- export checks


def _copy_run(small_run, tmp_path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(small_run.folder, run)
    return run


def _resign(run: Path) -> None:
    """Update the manifest's checksums, as a careful tamperer would: the reader's own checks
    must still catch what is wrong."""
    from jaxcath.output.rundir import file_hashes

    man = json.loads((run / "manifest.json").read_text())
    man["files"] = {k: v for k, v in file_hashes(run).items() if k != "manifest.json"}
    (run / "manifest.json").write_text(json.dumps(man))


def _export(run: Path, out: Path, name="mvmif-20-10", position=0):
    return run_cli(["export", str(run), "--name", name, "--position", str(position), "-o", str(out)])


def _arrays(run: Path) -> dict:
    with np.load(run / "trajectories.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


TAMPERING = {
    "edited config (valve 6 -> 30 mm)": lambda run: (run / "config.toml").write_text(
        (run / "config.toml").read_text().replace("diameter_mm = 6.0", "diameter_mm = 30.0")
    ),
    "truncated trajectories": lambda run: (run / "trajectories.npz").write_bytes(
        (run / "trajectories.npz").read_bytes()[:5000]
    ),
    "no manifest checksums": lambda run: (run / "manifest.json").write_text("{}"),
    "manifest not JSON": lambda run: (run / "manifest.json").write_text("{nope"),
}

RESIGNED = {
    "object arrays": lambda a: a.update(quaternion=a["quaternion"].astype(object)),
    "missing key": lambda a: a.pop("quaternion"),
    "NaN quaternion": lambda a: a["quaternion"].__setitem__((slice(None), 0), np.nan),
    "wrong shape": lambda a: a.update(quaternion=a["quaternion"][..., :3]),
    "strings for numbers": lambda a: a.update(bending_vector=a["bending_vector"].astype(str)),
}


@pytest.mark.parametrize("kind", list(TAMPERING))
def test_export_refuses_a_tampered_run(small_run, tmp_path, kind):
    run = _copy_run(small_run, tmp_path)
    TAMPERING[kind](run)
    out = tmp_path / "c.ply"
    rc, stdout, err = _export(run, out)
    _one_line_error(rc, stdout, err)
    assert not out.exists() and not list(tmp_path.glob(".c.ply*"))


@pytest.mark.parametrize("kind", list(RESIGNED))
def test_export_refuses_bad_arrays_even_with_matching_checksums(small_run, tmp_path, kind):
    run = _copy_run(small_run, tmp_path)
    arrays = _arrays(run)
    RESIGNED[kind](arrays)
    np.savez(run / "trajectories.npz", **arrays)
    _resign(run)
    out = tmp_path / "c.ply"
    rc, stdout, err = _export(run, out)
    _one_line_error(rc, stdout, err, "trajectories.npz")
    assert not out.exists()


def test_export_refuses_a_config_without_the_configuration(small_run, tmp_path):
    run = _copy_run(small_run, tmp_path)  # the old StopIteration: the name is not in the config's design
    text = (run / "config.toml").read_text().replace('only = "', 'only = "vmif-10,')
    text = text.replace("mvmif-20-10", "mvmif-10-10")
    (run / "config.toml").write_text(text)
    _resign(run)
    rc, stdout, err = _export(run, tmp_path / "c.ply")
    _one_line_error(rc, stdout, err, "config.toml", "mvmif-20-10")


def test_export_of_an_untouched_run_still_works(small_run, tmp_path):
    run = _copy_run(small_run, tmp_path)
    rc, out, err = _export(run, tmp_path / "c.stl")
    assert rc == 0, err and (tmp_path / "c.stl").is_file()


def _scale_penetration(run: Path) -> None:
    """The largest penetration of results.zarr tripled: its configuration's d_p, and every score
    normalised by it, change."""
    import zarr

    a = zarr.open_group(run / "results.zarr", mode="r+")["penetration"]
    p = a[...]
    p[np.unravel_index(np.nanargmax(p), p.shape)] *= 3
    a[...] = p


LOAD_TAMPERING = {
    "penetration scaled": (_scale_penetration, "results.zarr"),
    "alpha edited": (
        lambda run: (run / "config.toml").write_text(
            (run / "config.toml").read_text().replace("alpha = 0.7", "alpha = 0.2")
        ),
        "config.toml",
    ),
}


@pytest.mark.parametrize("kind", list(LOAD_TAMPERING))
def test_load_run_refuses_a_tampered_folder(small_run, tmp_path, kind):
    """Issue 22, finding 3: load_run checks manifest.json's checksums, so an edited store or
    config.toml is one line naming the file, not silently other scores; verify=False reads it."""
    from jaxcath.output.load import load_run

    run = _copy_run(small_run, tmp_path)
    tamper, name = LOAD_TAMPERING[kind]
    tamper(run)
    with pytest.raises(JaxcathError, match=f"{name} does not match the checksum") as exc:
        load_run(run)
    assert "\n" not in str(exc.value) and "verify=False" in str(exc.value)
    edited, want = load_run(run, verify=False).scores, small_run.result.scores
    assert not (np.array_equal(edited.d_p, want.d_p) and np.array_equal(edited.score, want.score))
    np.testing.assert_array_equal(load_run(small_run.folder).scores.score, small_run.result.scores.score)


def test_export_refuses_a_changed_store_beside_trajectories(small_run, tmp_path):
    run = _copy_run(small_run, tmp_path)
    assert (run / "trajectories.npz").is_file()
    _scale_penetration(run)
    rc, stdout, err = _export(run, tmp_path / "c.ply")
    _one_line_error(rc, stdout, err, "results.zarr does not match the checksum")
    assert not (tmp_path / "c.ply").exists()


def test_a_full_disk_while_writing_is_one_line_and_resumes(small_run, tmp_path, monkeypatch):
    """Issue 22, finding 4, where no small file system can be mounted: trajectories.npz's writer
    fails half-way with ENOSPC. One line naming the folder and the space the run needs, exit
    status 2, no half-written file in the staging folder, its finished block kept; then the same
    command resumes it to the uninterrupted run's bytes."""
    import errno

    import jaxcath.output.rundir as rundir
    from jaxcath.output.store import tree_hash

    def full(path, arrays):
        Path(path).write_bytes(b"PK\3\4 half a zip")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    args = ["sweep", *SMALL_OVERRIDES, f"output.root={tmp_path}", "output.run_id=full", "output.figures=false"]
    monkeypatch.setattr(rundir, "save_npz", full)
    rc, out, err = run_cli(args)
    _one_line_error(rc, out, err, "no space left on device", " MB", ".tmp-full", "output.run_id=full resumes")
    assert sorted(p.name for p in (tmp_path / ".tmp-full").iterdir()) == [".resume", "results.zarr"]
    monkeypatch.undo()
    rc, out, err = run_cli(args)
    assert rc == 0, err
    assert "resumed: 1 of 1 blocks" in out
    assert (tmp_path / "full" / "scores.csv").read_bytes() == (small_run.folder / "scores.csv").read_bytes()
    assert tree_hash(tmp_path / "full" / "results.zarr") == tree_hash(small_run.folder / "results.zarr")


def test_toml_strings_escape_control_characters():
    import tomllib
    from dataclasses import replace

    from jaxcath.config import SweepConfig, to_toml

    cfg = SweepConfig()
    cfg = replace(cfg, aorta=replace(cfg.aorta, mesh='a\nb\t"c"\\d\x01'))
    assert tomllib.loads(to_toml(cfg))["aorta"]["mesh"] == 'a\nb\t"c"\\d\x01'


# ----------------------------------------------------------------------------- compile cache


_CACHE_CHILD = textwrap.dedent("""
    import sys, warnings
    from pathlib import Path
    import numpy as np
    import jax, jax.numpy as jnp
    from jaxcath import runtime
    folder, repair = Path(sys.argv[1]), sys.argv[2] == "repair"
    if repair:
        runtime.enable_cache(str(folder), min_compile_time_s=0.0)
    else:  # what JAX alone does
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        print(float(jax.jit(lambda x: jnp.sum(jnp.sin(x) * 3 + jnp.cos(x) ** 2))(np.arange(7.0))))
    print("WARNED" if any("persistent compilation cache" in str(w.message) for w in caught) else "CLEAN")
""")


def _cache_child(folder: Path, mode: str) -> list[str]:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run(
        [sys.executable, "-c", _CACHE_CHILD, str(folder), mode], capture_output=True, text=True, env=env, timeout=120
    )
    assert p.returncode == 0, p.stderr
    return p.stdout.split()


def _entries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.name.startswith("jit__lambda") and p.name.endswith("-cache"))


@pytest.mark.parametrize("mode", ["jax-alone", "repair"])
@pytest.mark.slow
def test_a_corrupted_cache_entry(tmp_path, mode):
    """JAX alone warns and recompiles around a truncated entry on every run, forever; with
    jaxcath's repair the next run rewrites it and the run after that loads it cleanly."""
    folder = tmp_path / "cache"
    value, state = _cache_child(folder, mode)
    assert state == "CLEAN" and len(_entries(folder)) == 1
    entry = _entries(folder)[0]
    whole = entry.read_bytes()
    entry.write_bytes(whole[: len(whole) // 2])  # a kill mid-write
    second = _cache_child(folder, mode)
    third = _cache_child(folder, mode)
    assert second[0] == third[0] == value
    if mode == "jax-alone":
        assert second[1] == third[1] == "WARNED" and len(entry.read_bytes()) < len(whole)
    else:
        assert second[1] == third[1] == "CLEAN"
        assert entry.read_bytes() == whole  # written whole again (the same program)


def test_repair_cache_keeps_good_entries_and_remembers_them(tmp_path):
    import zlib

    from jaxcath.runtime import repair_cache

    good, bad = tmp_path / "jit_a-1-cache", tmp_path / "jit_b-2-cache"
    good.write_bytes(zlib.compress(b"x" * 1000))
    bad.write_bytes(zlib.compress(b"y" * 1000)[:-7])
    (tmp_path / "jit_b-2-atime").write_bytes(b"12345678")
    assert repair_cache(tmp_path) == ["jit_b-2-cache"]
    assert good.exists() and not bad.exists() and not (tmp_path / "jit_b-2-atime").exists()
    assert json.loads((tmp_path / ".jaxcath-verified.json").read_text()).keys() == {"jit_a-1-cache"}
    assert repair_cache(tmp_path) == []


# ----------------------------------------------------------------------------- device count


_DEVICES_CHILD = textwrap.dedent("""
    import os, sys
    import numpy as np
    from jaxcath import runtime
    runtime.xla_flags(devices=int(sys.argv[1]))
    runtime.enable_cache()
    import jax
    from jaxcath import load_config, run_sweep
    cfg = load_config(None, sys.argv[4:] + [f"fit.workers={sys.argv[2]}"])
    r = run_sweep(cfg)
    assert len(jax.devices()) == int(sys.argv[1])
    np.savez(sys.argv[3], q=r.q, w=r.w, objective=r.objective, status=r.status, score=r.scores.score)
""")


@pytest.mark.slow
def test_results_do_not_depend_on_the_device_count(tmp_path):
    """1, 2 and 4 host devices (and 1, 2, 3 solver threads) give bitwise the same fits."""
    runs = [(1, 1), (2, 2), (4, 3)]
    procs = []
    for devices, workers in runs:
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        out = tmp_path / f"d{devices}.npz"
        procs.append(
            (
                out,
                subprocess.Popen(
                    [sys.executable, "-c", _DEVICES_CHILD, str(devices), str(workers), str(out), *SMALL_OVERRIDES],
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                ),
            )
        )
    for out, p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    ref = np.load(procs[0][0])
    for out, _ in procs[1:]:
        got = np.load(out)
        for k in ref.files:
            np.testing.assert_array_equal(got[k], ref[k], err_msg=f"{out.name}: {k}")


# ----------------------------------------------------------------------------- eq. (11), once


def _old_scores(L, mask, c, pen, w, alpha, beta, failed):
    """score_configurations as it was before eq. (11) moved into score_of (issue 23): a numpy
    twin of the ranking's arithmetic, which must stay byte-identical."""
    C, K = L.shape
    n_pos = np.bincount(c, minlength=C)
    n_failed = np.bincount(c, weights=failed.astype(float), minlength=C)
    d_p = np.sqrt(np.bincount(c, weights=pen, minlength=C))
    kappa = np.hypot(w[..., 0], w[..., 1])
    kmax = np.zeros((C, K))
    np.maximum.at(kmax, c, np.where(mask[c], kappa, 0.0))
    theta = np.max(L * kmax, axis=1)
    ranked = (n_pos > 0) & (n_failed == 0)

    def norm(x):
        m = float(np.max(x[ranked])) if ranked.any() else 0.0
        return x / m if m > 0 else np.zeros_like(x)

    return np.where(ranked, alpha * norm(d_p) + beta * norm(theta), np.nan)


def test_score_of_against_its_numpy_twin():
    import jax.numpy as jnp

    from jaxcath.study.score import score_of

    rng = np.random.default_rng(3)
    d, t = rng.uniform(0, 30, 50), rng.uniform(0, 2, 50)
    d_ref, t_ref, a, b = 31.5, 2.25, 0.7, 0.3
    s = score_of(d, t, d_ref, t_ref, a, b)
    assert isinstance(s, np.ndarray) and s.dtype == np.float64  # the host's ranking stays numpy
    np.testing.assert_array_equal(s, a * (d / d_ref) + b * (t / t_ref))
    np.testing.assert_allclose(np.asarray(score_of(jnp.asarray(d), jnp.asarray(t), d_ref, t_ref, a, b)), s, rtol=1e-15)
    # a normaliser of 0 (nothing touches, or nothing bends) drops its term
    np.testing.assert_array_equal(score_of(d * 0, t, 0.0, t_ref, a, b), b * (t / t_ref))
    np.testing.assert_array_equal(score_of(d, t * 0, d_ref, 0.0, a, b), a * (d / d_ref))
    # per-patient normalisers broadcast (study.optimize.exact_objective)
    dd = rng.uniform(0, 1, (4, 3))
    refs = np.array([0.5, 0.0, 2.0])
    want = a * np.where(refs > 0, dd / np.where(refs > 0, refs, 1), 0) + b * dd / 2
    np.testing.assert_allclose(score_of(dd, dd, refs, 2.0, a, b), want, rtol=1e-15)


def test_ranking_through_score_of_is_the_old_ranking():
    from jaxcath.study.score import score_configurations

    rng = np.random.default_rng(4)
    C, K, N = 12, 2, 200

    class B:
        actuator_length = rng.choice([10.0, 20.0, 30.0, 90.0], (C, K))
        actuator_mask = rng.random((C, K)) < 0.7

    c = np.sort(rng.integers(0, C, N))
    pen = np.where(rng.random(N) < 0.5, 0.0, rng.uniform(0, 5, N))
    w = rng.normal(0, 0.05, (N, K, 2))
    failed = rng.random(N) < 0.03
    s = score_configurations(B, c, pen, w, 0.7, 0.3, failed)
    np.testing.assert_array_equal(s.score, _old_scores(B.actuator_length, B.actuator_mask, c, pen, w, 0.7, 0.3, failed))
    # no contact anywhere: the d_p term drops out, as before
    s0 = score_configurations(B, c, pen * 0, w, 0.7, 0.3, failed)
    np.testing.assert_array_equal(
        s0.score, _old_scores(B.actuator_length, B.actuator_mask, c, pen * 0, w, 0.7, 0.3, failed)
    )


def test_score_of_gradient_matches_finite_differences():
    import jax

    from jaxcath.study.score import score_of, score_partials

    x0 = np.array([12.3, 0.81, 40.0, 1.7])  # d, theta, d_ref, theta_ref (float64: conftest's x64)
    f = lambda x: score_of(x[0], x[1], x[2], x[3], 0.7, 0.3)
    g = np.asarray(jax.grad(f)(jax.numpy.asarray(x0)))
    h = 1e-6
    fd = np.array([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(g, fd, rtol=1e-8)
    gd, gt = score_partials(np.array([x0[0]]), np.array([x0[1]]), x0[2], x0[3], 0.7, 0.3)
    np.testing.assert_allclose([gd[0], gt[0]], fd[:2], rtol=1e-8)


def test_theta_of_arcs_on_their_bound_is_closed_form():
    """An actuator bent to its bound kappa_max = 2 pi / (L + delta) (eq. 8) at some position:
    theta = max_k L_k / R_k,min = max_k 2 pi L_k / (L_k + delta), through bending_terms on the
    host (the ranking) and traced (the gradients), whose w-derivative is L w / |w| (0 at w = 0)."""
    import jax
    import jax.numpy as jnp

    from jaxcath.study.score import bending_terms, curvature, score_configurations

    delta = 20.0
    L = np.array([[30.0, 50.0], [10.0, 0.0]])
    mask = np.array([[True, True], [True, False]])

    class B:
        actuator_length = L
        actuator_mask = mask

    kmax = 2 * np.pi / (L + delta)
    phi = np.array([0.3, 1.1])
    c = np.array([0, 0, 1])
    # position 0 bends both actuators to half their bound, position 1 to the bound
    w = np.zeros((3, 2, 2))
    for j, f in enumerate([0.5, 1.0]):
        w[j] = f * kmax[0][:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    w[2, 0] = kmax[1, 0] * np.array([np.cos(0.2), np.sin(0.2)])
    s = score_configurations(B, c, np.zeros(3), w, 0.7, 0.3)
    expect = [max(2 * np.pi * 30 / 50, 2 * np.pi * 50 / 70), 2 * np.pi * 10 / 30]
    np.testing.assert_allclose(s.theta, expect, rtol=1e-14)
    np.testing.assert_allclose(s.r_min[0], 1 / kmax[0], rtol=1e-14)
    # traced: the same terms, and the derivative of L |w| is L w / |w|, zero at w = 0
    terms = lambda w: bending_terms(jnp.asarray(L[0]), curvature(w), jnp.asarray(mask[0]))
    np.testing.assert_allclose(np.asarray(terms(jnp.asarray(w[1]))), 2 * np.pi * L[0] / (L[0] + delta), rtol=1e-14)
    jac = np.asarray(jax.jacfwd(terms)(jnp.asarray(w[1])))
    for k in range(2):
        np.testing.assert_allclose(jac[k, k], L[0, k] * w[1, k] / np.linalg.norm(w[1, k]), rtol=1e-12)
    assert np.all(np.isfinite(np.asarray(jax.jacfwd(terms)(jnp.zeros((2, 2))))))
    np.testing.assert_array_equal(np.asarray(jax.jacfwd(terms)(jnp.zeros((2, 2)))), 0.0)
