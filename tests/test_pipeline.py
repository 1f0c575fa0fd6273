"""End to end: one small sweep (the session fixture ``small_run``) against the run-folder contract,
then ``jaxcath export`` on it. No further sweep is run here."""

from __future__ import annotations

import csv
import json
import math
import re

import matplotlib.image as mpimg
import numpy as np
import pytest
import trimesh
from conftest import SMALL_NAMES
from scipy.spatial import cKDTree

from jaxcath import cli
from jaxcath.anatomy.builtin import builtin_aorta
from jaxcath.catheter.design import enumerate_configurations
from jaxcath.catheter.mesh import mesh_template
from jaxcath.config import load_config
from jaxcath.errors import JaxcathError
from jaxcath.output.rundir import write_run

HEADER = "rank,name,family,lengths_mm,catheter_length_mm,positions,d_p,theta_rad,score,problems_failed,note"
SPACING = 6.0  # aorta.spacing_mm of the small run
# Table I (configs/default.toml), used as an independent check of the packaged lengths
RIGID_MM = {"valve": 25.0, "ivus": 15.0, "force": 20.0}
SPACER_MM = 5.0
DELTA_MM = 20.0
POINT_SPACING_MM = 2.15


def _lengths(name: str) -> list[float]:
    return [float(x) for x in name.split("-")[1:]]


def _family(name: str) -> int:
    letters = name.split("-")[0]
    return 2 if "m" in letters[letters.index("v") :] else 1


def _catheter_length(name: str) -> float:
    return sum(RIGID_MM.values()) + sum(_lengths(name)) + 2 * SPACER_MM * len(_lengths(name))


def _n_samples(name: str) -> int:
    """Centre-line samples of a catheter: its proximal end, then ceil(l / 2.15) per part."""
    parts = []
    letters = name.split("-")[0]
    acts = iter(_lengths(name))
    for ch in letters:
        if ch == "m":
            parts += [SPACER_MM, next(acts), SPACER_MM]
        elif ch == "v":
            parts.append(RIGID_MM["valve"])
    parts += [RIGID_MM["ivus"], RIGID_MM["force"]]  # the "if" at the tip
    return 1 + sum(max(1, math.ceil(p / POINT_SPACING_MM - 1e-9)) for p in parts)


@pytest.fixture(scope="module")
def run(small_run):
    return small_run.folder


@pytest.fixture(scope="module")
def traj(run):
    with np.load(run / "trajectories.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def rows(run):
    with open(run / "scores.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def centerline(run):
    return np.loadtxt(run / "aorta_centerline.csv", delimiter=",", skiprows=1)


def _arc(cl):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cl, axis=0), axis=1))])


# ----------------------------------------------------------------------------- the folder


def test_run_folder_complete_and_no_tmp(small_run):
    assert small_run.rc == 0
    assert sorted(p.name for p in small_run.root.iterdir()) == ["small"]  # no .tmp-*, nothing else
    expected = {
        "scores.csv",
        "trajectories.npz",
        "aorta_centerline.csv",
        "aorta.ply",
        "config.toml",
        "manifest.json",
        "scores.png",
        "aorta_3d.png",
        "profiles.png",
    }
    assert expected <= {p.name for p in small_run.folder.iterdir()}
    assert not list(small_run.root.rglob(".tmp-*"))


def test_scores_csv(run, rows, traj):
    assert (run / "scores.csv").read_text().splitlines()[0] == HEADER
    C = len(traj["names"])
    assert len(rows) == C == 3
    assert [int(r["rank"]) for r in rows] == list(range(1, C + 1))
    scores = [float(r["score"]) for r in rows]
    assert all(np.isfinite(scores)) and scores == sorted(scores)
    assert {r["name"] for r in rows} == set(SMALL_NAMES)
    names = list(traj["names"])
    d_p_all, theta_all = [], []
    for r in rows:
        name = r["name"]
        assert re.fullmatch(r"\d+(-\d+)*", r["lengths_mm"]), r["lengths_mm"]
        assert r["lengths_mm"] == name.split("-", 1)[1]
        assert int(r["family"]) == _family(name)
        assert float(r["catheter_length_mm"]) == pytest.approx(_catheter_length(name))
        ci = names.index(name)
        v = traj["valid"][ci]
        assert int(r["positions"]) == v.sum() > 0
        # eq. (11) ingredients, recomputed from trajectories.npz
        d_p = math.sqrt(traj["penetration"][ci, v].sum())
        assert float(r["d_p"]) == pytest.approx(d_p, rel=1e-5, abs=1e-6)
        rad = traj["radius"][ci, v][:, : len(_lengths(name))]
        theta = max(L / np.min(rad[:, k]) for k, L in enumerate(_lengths(name)))
        assert float(r["theta_rad"]) == pytest.approx(theta, rel=1e-5)
        d_p_all.append(float(r["d_p"]))
        theta_all.append(float(r["theta_rad"]))
    d_p_all, theta_all = np.array(d_p_all), np.array(theta_all)
    expect = 0.7 * d_p_all / d_p_all.max() + 0.3 * theta_all / theta_all.max()
    np.testing.assert_allclose(scores, expect, rtol=1e-4)


def test_trajectories_arrays(traj):
    z = traj
    C = 3
    assert z["names"].dtype.kind == "U" and z["names"].shape == (C,)
    pos = z["position_index"]
    assert pos.dtype.kind == "i" and pos.ndim == 2 and pos.shape[0] == C
    J = pos.shape[1]
    valid = z["valid"]
    assert valid.dtype == bool and valid.shape == (C, J)
    np.testing.assert_array_equal(valid, pos >= 0)
    assert np.all(pos[~valid] == -1)
    K = z["radius"].shape[2]
    assert K == 2  # design.max_actuators
    for key, shape in [
        ("objective", (C, J)),
        ("penetration", (C, J)),
        ("quaternion", (C, J, 4)),
        ("radius", (C, J, K)),
        ("eta", (C, J, K)),
        ("status", (C, J)),
    ]:
        assert z[key].shape == shape, key
    assert z["objective"].dtype.kind == "f" and z["status"].dtype.kind == "i"

    assert np.all(np.isfinite(z["objective"][valid])) and np.all(z["objective"][valid] >= 0)
    assert np.all(np.isnan(z["objective"][~valid]))
    assert np.all(np.isfinite(z["penetration"][valid])) and np.all(z["penetration"][valid] >= 0)
    np.testing.assert_allclose(np.linalg.norm(z["quaternion"][valid], axis=-1), 1.0, atol=1e-5)
    assert set(np.unique(z["status"][valid])) <= {0, 1, 2, 3}
    assert np.all(z["status"][~valid] == -1)

    for ci, name in enumerate(z["names"]):
        v = valid[ci]
        lengths = _lengths(name)
        for k in range(K):
            r = z["radius"][ci, v, k]
            eta = z["eta"][ci, v, k]
            if k < len(lengths):
                r_min = (lengths[k] + DELTA_MM) / (2 * math.pi)  # eq. (8)
                assert not np.any(np.isnan(r)), (name, k)
                assert np.all(r >= r_min * (1 - 1e-5)), (name, k, r.min(), r_min)
                assert np.all((eta > -math.pi) & (eta <= math.pi)), (name, k)
            else:  # no such actuator: padding
                assert np.all(np.isnan(r)) and np.all(np.isnan(eta))
        # the sweep actually bends its actuators somewhere (it would be a vacuous check otherwise)
        assert np.isfinite(z["radius"][ci, v, 0]).any()


def test_points(traj, centerline):
    z = traj
    pts = z["points"]
    C, J = z["valid"].shape
    assert pts.ndim == 4 and pts.shape[:2] == (C, J) and pts.shape[3] == 3
    assert np.all(np.isnan(pts[~z["valid"]]))
    for ci, name in enumerate(z["names"]):
        v = np.nonzero(z["valid"][ci])[0]
        P_c = _n_samples(name)
        L = _catheter_length(name)
        for slot in v:
            p = pts[ci, slot]
            finite = np.all(np.isfinite(p), axis=1)
            assert finite[:P_c].all() and not finite[P_c:].any(), (name, slot)  # NaN padding at the end
            assert np.all(np.isnan(p[P_c:]))
            q = p[:P_c]
            # the proximal end is the aorta centre-line point q_j
            np.testing.assert_allclose(q[0], centerline[z["position_index"][ci, slot]], atol=1e-3)
            seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
            assert seg.max() <= POINT_SPACING_MM + 1e-3
            assert 0.995 * L <= seg.sum() <= L + 1e-3  # arc length is conserved (chords of arcs)


def test_positions(traj, centerline):
    s = _arc(centerline)
    z = traj
    for ci, name in enumerate(z["names"]):
        v = z["valid"][ci]
        Jc = int(v.sum())
        assert v[:Jc].all() and not v[Jc:].any()  # valid slots are a prefix
        np.testing.assert_array_equal(z["position_index"][ci, :Jc], np.arange(Jc))
        L = _catheter_length(name)
        # a catheter following the centre line from the last position ends within one spacing
        # of the centre line's end, and one position further would overshoot
        assert abs(s[Jc - 1] + L - s[-1]) <= SPACING
        assert Jc == len(s) or s[Jc] + L > s[-1] + 0.5 * SPACING - 1e-9
        # the fitted catheter's tip at the last position: near the centre line's end. Two
        # spacings, not one: mmvif-40-10 ends in 60 mm of rigid parts that cannot follow the
        # arch, and its tip stops ~9.5 mm short of the end (default fit settings too).
        p = z["points"][ci, Jc - 1]
        tip = p[np.all(np.isfinite(p), axis=1)][-1]
        assert np.linalg.norm(tip - centerline[-1]) <= 2 * SPACING, name
        # and at the first position the tip is a whole catheter length away from the end
        p0 = z["points"][ci, 0]
        tip0 = p0[np.all(np.isfinite(p0), axis=1)][-1]
        assert np.linalg.norm(tip0 - centerline[-1]) > np.linalg.norm(tip - centerline[-1])


def test_aorta_files(run, centerline):
    assert (run / "aorta_centerline.csv").read_text().splitlines()[0] == "x,y,z"
    ref = builtin_aorta(seed=0, spacing_mm=SPACING, mesh_spacing_mm=0.6)
    np.testing.assert_allclose(centerline, ref.centerline, atol=1e-5)
    assert len(centerline) == 75  # 445 mm at 6 mm
    mesh = trimesh.load(run / "aorta.ply", process=False)
    assert isinstance(mesh, trimesh.Trimesh)
    assert mesh.is_watertight
    assert mesh.volume > 0
    assert len(mesh.vertices) == len(ref.vertices) and len(mesh.faces) == len(ref.faces)
    np.testing.assert_allclose(mesh.vertices, ref.vertices, atol=1e-4)


def test_config_toml_roundtrip(run, small_run):
    cfg = load_config(run / "config.toml")
    assert cfg == small_run.result.cfg
    assert cfg == load_config(None, small_run.overrides)
    assert cfg.design.only == ",".join(SMALL_NAMES) and cfg.fit.iterations == 3


def test_manifest(run, traj):
    m = json.loads((run / "manifest.json").read_text())
    assert m["problems"] == int(traj["valid"].sum())
    assert m["configurations"] == 3
    t = m["timings_s"]
    for key in ("compile", "fit", "penetration", "total"):
        assert key in t and t[key] >= 0, key
    assert t["total"] >= t["compile"] + t["fit"] + t["penetration"] - 1e-3
    st = traj["status"][traj["valid"]]
    names = ["converged", "iteration_limit", "non_finite", "infeasible"]
    assert m["status_counts"] == {n: int(np.sum(st == k)) for k, n in enumerate(names)}


@pytest.mark.parametrize("name", ["scores.png", "aorta_3d.png", "profiles.png"])
def test_figures(run, name):
    path = run / name
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert img[..., :3].std() > 0.01  # not a blank canvas


def test_stdout_matches_scores(small_run, rows):
    lines = small_run.stdout.splitlines()[1:]  # after the size estimate
    assert lines[0] == f"run folder: {small_run.folder}"
    table = [ln.split() for ln in lines[4:]]
    assert [t[1] for t in table] == [r["name"] for r in rows]
    assert [int(t[0]) for t in table] == [int(r["rank"]) for r in rows]


# ----------------------------------------------------------------------------- write_run failures
# (cheap: they reuse the in-memory result; no sweep)


def test_write_run_refuses_existing_run_id(small_run):
    before = sorted(p.name for p in small_run.folder.iterdir())
    with pytest.raises(JaxcathError, match="output.run_id"):
        write_run(small_run.result, small_run.root, "small", figures=False)
    assert sorted(p.name for p in small_run.root.iterdir()) == ["small"]
    assert sorted(p.name for p in small_run.folder.iterdir()) == before


def test_write_run_failure_leaves_nothing(small_run, tmp_path, monkeypatch):
    import jaxcath.report.run_figures

    def boom(*a, **k):
        raise RuntimeError("figure failure")

    monkeypatch.setattr(jaxcath.report.run_figures, "make_figures", boom)
    with pytest.raises(RuntimeError, match="figure failure"):
        write_run(small_run.result, tmp_path / "out", "x", figures=True)
    assert not (tmp_path / "out").exists()  # neither the run folder nor .tmp-x, nor the root it made


def test_write_run_generated_id_never_overwrites(small_run, tmp_path):
    a = write_run(small_run.result, tmp_path, figures=False)
    b = write_run(small_run.result, tmp_path, figures=False)  # a generated id is unique per call
    assert a != b and re.fullmatch(r"\d{8}-\d{6}-[0-9a-f]{8}", a.name)
    assert (a / "scores.csv").read_text() == (b / "scores.csv").read_text()
    with pytest.raises(JaxcathError, match="already exists"):  # an explicit id is never suffixed
        write_run(small_run.result, tmp_path, a.name, figures=False)
    assert not list(tmp_path.glob(".tmp-*"))


# ----------------------------------------------------------------------------- export


def _template(small_run, name):
    cfg = small_run.result.cfg
    conf = next(c for c in enumerate_configurations(cfg.components, cfg.design) if c.name == name)
    return mesh_template(conf, cfg.design.mesh_resolution_mm)


def test_export_ply(small_run, traj, tmp_path, capsys):
    out = tmp_path / "sub" / "c.ply"
    rc = cli.main(["export", str(small_run.folder), "--name", "mmvif-40-10", "--position", "0", "-o", str(out)])
    assert rc == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert sorted(p.name for p in out.parent.iterdir()) == ["c.ply"]  # no temporary left
    mesh = trimesh.load(out, process=False)
    t = _template(small_run, "mmvif-40-10")
    assert len(mesh.vertices) == len(t.s) and len(mesh.faces) == len(t.faces)
    assert mesh.is_watertight and mesh.volume > 0
    ci = list(traj["names"]).index("mmvif-40-10")
    slot = int(np.nonzero(traj["position_index"][ci] == 0)[0][0])
    p = traj["points"][ci, slot]
    p = p[np.all(np.isfinite(p), axis=1)]
    # every vertex lies on the surface around the trajectory: within the largest part radius
    # (valve, 3 mm) of the centre line, whose samples are <= 2.15 mm apart
    d, _ = cKDTree(p).query(mesh.vertices)
    assert d.max() <= math.hypot(3.0, POINT_SPACING_MM / 2) + 0.05
    assert np.linalg.norm(mesh.vertices.mean(axis=0) - p.mean(axis=0)) < 10.0
    # and the surface covers the whole trajectory (its rings are <= 1.1 mm apart, radius <= 3 mm)
    d2, _ = cKDTree(mesh.vertices).query(p)
    assert d2.max() <= math.hypot(3.0, 1.1 / 2) + 0.01


def test_export_stl_matches_ply(small_run, tmp_path):
    args = ["export", str(small_run.folder), "--name", "mvmif-20-10", "--position", "3"]
    assert cli.main(args + ["-o", str(tmp_path / "c.ply")]) == 0
    assert cli.main(args + ["-o", str(tmp_path / "c.STL")]) == 0
    ply = trimesh.load(tmp_path / "c.ply", process=False)
    stl = trimesh.load(tmp_path / "c.STL", process=False)
    t = _template(small_run, "mvmif-20-10")
    assert len(ply.vertices) == len(t.s)
    assert len(stl.faces) == len(t.faces)
    np.testing.assert_allclose(stl.triangles, ply.triangles, atol=1e-4)


def _export_error(small_run, capsys, name, position, out):
    rc = cli.main(["export", str(small_run.folder), "--name", name, "--position", str(position), "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 2
    assert cap.out == ""
    msg = cap.err.rstrip("\n")
    assert "\n" not in msg and msg.startswith("jaxcath: error: ")
    assert not out.exists()
    return msg


def test_export_unknown_config_suggests(small_run, tmp_path, capsys):
    msg = _export_error(small_run, capsys, "mmvif-40-11", 0, tmp_path / "c.ply")
    assert "mmvif-40-11" in msg and "did you mean 'mmvif-40-10'" in msg


@pytest.mark.parametrize("position", [-1, 10_000, "last+1"])
def test_export_invalid_position(small_run, traj, tmp_path, capsys, position):
    ci = list(traj["names"]).index("mmvif-40-10")
    if position == "last+1":  # a valid position of other configurations, not of this one
        position = int(traj["valid"][ci].sum())
        assert traj["valid"].sum(axis=1).max() > position
    msg = _export_error(small_run, capsys, "mmvif-40-10", position, tmp_path / "c.ply")
    assert "--position" in msg and str(position) in msg


def test_export_bad_suffix(small_run, tmp_path, capsys):
    msg = _export_error(small_run, capsys, "mmvif-40-10", 0, tmp_path / "c.obj")
    assert ".ply" in msg and ".stl" in msg


def test_export_not_a_run_folder(tmp_path, capsys):
    rc = cli.main(["export", str(tmp_path), "--name", "vmif-20", "--position", "0", "-o", str(tmp_path / "c.ply")])
    err = capsys.readouterr().err.rstrip("\n")
    assert rc == 2 and "\n" not in err and "not a run folder" in err


def _sign(run):
    """A manifest with the checksums of the folder's files (as a run writes it)."""
    from jaxcath.output.rundir import sha256_file

    files = {p.name: sha256_file(p) for p in run.iterdir() if p.name != "manifest.json"}
    (run / "manifest.json").write_text(json.dumps({"files": files}))


def test_export_configuration_without_positions(small_run, tmp_path, capsys):
    # a run folder in which mmvif-40-10 has no position (as a real run with a catheter longer than
    # the centre line has, e.g. design.length_max_mm=400 design.only=mvif-400,mvif-10)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text((small_run.folder / "config.toml").read_text())
    with np.load(small_run.folder / "trajectories.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    ci = list(arrays["names"]).index("mmvif-40-10")
    arrays["valid"][ci] = False
    arrays["position_index"][ci] = -1
    np.savez(run / "trajectories.npz", **arrays)
    _sign(run)
    rc = cli.main(["export", str(run), "--name", "mmvif-40-10", "--position", "0", "-o", str(tmp_path / "c.ply")])
    err = capsys.readouterr().err.rstrip("\n")
    assert rc == 2 and "\n" not in err and "--position" in err
    assert not (tmp_path / "c.ply").exists()


def test_the_same_command_gives_the_same_bytes(small_run, tmp_path, capsys):
    """Determinism: the same sweep again (another run id) writes a byte-identical scores.csv,
    trajectories.npz and results.zarr."""
    from jaxcath.output.store import tree_hash

    root = tmp_path / "again"
    overrides = [o for o in small_run.overrides if not o.startswith(("output.root=", "output.run_id="))]
    assert cli.main(["sweep", *overrides, f"output.root={root}", "output.run_id=again"]) == 0
    capsys.readouterr()
    assert (root / "again" / "scores.csv").read_bytes() == (small_run.folder / "scores.csv").read_bytes()
    a = np.load(small_run.folder / "trajectories.npz", allow_pickle=False)
    b = np.load(root / "again" / "trajectories.npz", allow_pickle=False)
    assert a.files == b.files
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert (root / "again" / "trajectories.npz").read_bytes() == (small_run.folder / "trajectories.npz").read_bytes()
    assert tree_hash(root / "again" / "results.zarr") == tree_hash(small_run.folder / "results.zarr")


def test_any_subset_has_the_design_spaces_shapes(no_compile):
    """One compiled program for the whole design space: a one-configuration sweep's padded
    device data has the full sweep's shapes (so it reuses the full sweep's program)."""
    from jaxcath.study.stages import build_problems, design_space_pads

    aorta = builtin_aorta()
    full = build_problems(load_config(None, []), [aorta])
    one = build_problems(load_config(None, ["design.only=vmif-10"]), [aorta])
    assert [x.shape for x in one.data] == [x.shape for x in full.data]
    assert one.window == full.window
    pads = design_space_pads(load_config(None, []))
    assert full.data.part_length.shape[0] == pads.C >= 110
    assert one.batch.n_configs == 1 and one.batch.sample_part.shape[1] == full.batch.sample_part.shape[1]
