"""Patient anatomy through the command line: every malformed input is one line and no run
folder; every mesh format of the real phantom gives the same centre line; a cohort of real
anatomies runs in one solve."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_OVERRIDES
from helpers import run_cli
from malformed_corpus import write_corpus

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CATHSIM = DATA / "cathsim" / "low_tort.stl"
SYNTH = DATA / "synthaorta" / "SynthAortaDataset"
needs_data = pytest.mark.skipif(
    not (CATHSIM.is_file() and SYNTH.is_dir()),
    reason="../shared/data (CathSim phantom, SynthAorta) is not beside the repository",
)


def _tube_stl(path: Path) -> Path:
    import trimesh

    trimesh.creation.cylinder(radius=12.0, height=300.0, sections=48).export(path)
    return path


def test_every_malformed_file_is_one_line_and_no_run_folder(tmp_path, no_compile):
    corpus = write_corpus(tmp_path / "corpus")
    good_mesh = _tube_stl(tmp_path / "tube.stl")
    root = tmp_path / "outputs"
    assert len(corpus) >= 40
    for path, expected, loader in corpus:
        key = "aorta.mesh" if loader == "mesh" else "aorta.centerline"
        extra = [] if loader == "mesh" else [f"aorta.mesh={good_mesh}"]
        rc, out, err = run_cli(["sweep", f"{key}={path}", *extra, f"output.root={root}"])
        assert rc == 2, (path, out, err)
        assert err.count("\n") == 1 and err.startswith("jaxcath: error: "), (path, err)
        assert path.name in err and expected in err, (path, expected, err)
        assert "Traceback" not in err
        assert not root.exists() or not any(root.iterdir()), f"{path}: a run folder was written"


def test_centerline_outside_the_mesh_is_rejected(tmp_path, no_compile):
    mesh = _tube_stl(tmp_path / "tube.stl")
    far = tmp_path / "far.csv"
    np.savetxt(
        far,
        np.column_stack([np.full(20, 100.0), np.zeros(20), np.linspace(-100, 100, 20)]),
        delimiter=",",
        header="x,y,z",
        comments="",
    )
    rc, _, err = run_cli(["sweep", f"aorta.mesh={mesh}", f"aorta.centerline={far}", f"output.root={tmp_path / 'o'}"])
    assert rc == 2 and "far.csv" in err and "outside" in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_centerline_command_errors(tmp_path):
    mesh = _tube_stl(tmp_path / "tube.stl")
    rc, _, err = run_cli(["centerline", str(mesh), "-o", str(tmp_path / "out.txt")])
    assert rc == 2 and ".csv" in err and err.count("\n") == 1
    rc, _, err = run_cli(["centerline", str(tmp_path / "nope.stl"), "-o", str(tmp_path / "c.csv")])
    assert rc == 2 and "nope.stl" in err and err.count("\n") == 1
    assert not (tmp_path / "c.csv").exists()


def test_centerline_command_on_a_tube_with_seeds(tmp_path):
    mesh = _tube_stl(tmp_path / "tube.stl")
    out = tmp_path / "cl.csv"
    rc, stdout, err = run_cli(
        ["centerline", str(mesh), "--start", "0", "0", "-140", "--end", "0", "0", "140", "-o", str(out)]
    )
    assert rc == 0, err
    with open(out) as fh:
        assert fh.readline().strip() == "x,y,z"
    p = np.loadtxt(out, delimiter=",", skiprows=1)
    assert p[0, 2] < p[-1, 2]  # from --start to --end
    assert np.abs(p[:, :2]).max() < 0.5  # on the axis


def _read_cl(path):
    return np.loadtxt(path, delimiter=",", skiprows=1)


def _mean_dist(a, b):
    from scipy.spatial import cKDTree

    from jaxcath.polyline import resample_polyline

    return float(cKDTree(resample_polyline(b, 0.2)).query(a)[0].mean())


@needs_data
@pytest.mark.slow
def test_every_format_of_the_real_phantom_gives_the_same_centre_line(tmp_path):
    """The CathSim phantom (metres, open, branched, thick-walled) written as every supported format."""
    import trimesh

    from jaxcath.meshes.io import read_mesh, write_vtk, write_vtp

    v, f = read_mesh(CATHSIM)
    m = trimesh.Trimesh(v, f, process=False)
    files = {"stl-binary": CATHSIM}
    for ext in ("obj", "ply", "off", "glb"):
        files[ext] = tmp_path / f"phantom.{ext}"
        m.export(files[ext])
    files["stl-ascii"] = tmp_path / "phantom_ascii.stl"
    files["stl-ascii"].write_bytes(trimesh.exchange.stl.export_stl_ascii(m).encode())
    files["vtp"] = tmp_path / "phantom.vtp"
    write_vtp(files["vtp"], v, f, compress=True)
    files["vtk"] = tmp_path / "phantom.vtk"
    write_vtk(files["vtk"], v, f, binary=True)
    lines = {}
    for kind, path in files.items():
        out = tmp_path / f"cl-{kind}.csv"
        rc, stdout, err = run_cli(["centerline", str(path), "-o", str(out)])
        assert rc == 0, (kind, err)
        assert "metres" in stdout, (kind, stdout)
        lines[kind] = _read_cl(out)
    ref = lines["stl-binary"]
    length = np.linalg.norm(np.diff(ref, axis=0), axis=1).sum()
    assert 200 < length < 260  # about 233 mm
    for kind, p in lines.items():
        assert _mean_dist(p, ref) < 0.5, kind


@needs_data
@pytest.mark.slow
def test_centerline_command_on_synthaorta(tmp_path):
    out = tmp_path / "s1.csv"
    rc, stdout, err = run_cli(["centerline", f"synthaorta:{SYNTH}#1", "-o", str(out)])
    assert rc == 0, err
    from jaxcath.anatomy.synthaorta import read_synthaorta

    skel = read_synthaorta(SYNTH, 1).main_path
    p = _read_cl(out)
    assert _mean_dist(p, skel) < 1.5
    assert np.linalg.norm(p[0] - skel[0]) < 5 and np.linalg.norm(p[-1] - skel[-1]) < 5  # access -> valve


@needs_data
@pytest.mark.slow
def test_cohort_of_real_anatomies(tmp_path):
    """A SynthAorta case and the CathSim phantom (loaded, repaired, centre line extracted) in one solve."""
    root = tmp_path / "outputs"
    rc, stdout, err = run_cli(
        [
            "cohort",
            *SMALL_OVERRIDES,
            f"output.root={root}",
            "output.run_id=real",
            "output.figures=false",
            "--patients",
            f"synthaorta:{SYNTH}#1",
            str(CATHSIM),
        ]
    )
    assert rc == 0, err
    folder = root / "real"
    summary = json.loads((folder / "cohort.json").read_text())
    assert [p["name"] for p in summary["patients"]] == ["synthaorta-1", "low_tort"]
    man = json.loads((folder / "low_tort" / "manifest.json").read_text())
    notes = " ".join(man["aorta_notes"])
    assert "metres" in notes and "capped" in notes and "extracted" in notes
    assert man["status_counts"]["non_finite"] == 0 and man["status_counts"]["infeasible"] == 0
    rows = list(csv.DictReader(open(folder / "cohort.csv")))
    assert rows[0]["pick"] == "1"
    for p in ("low_tort", "synthaorta-1"):
        assert all(np.isfinite(float(r[f"score_{p}"])) for r in rows), p
    man1 = json.loads((folder / "synthaorta-1" / "manifest.json").read_text())
    assert man1["status_counts"]["non_finite"] == 0 and man1["status_counts"]["infeasible"] == 0
    assert 'mesh = "synthaorta:' in (folder / "synthaorta-1" / "config.toml").read_text()


@needs_data
@pytest.mark.slow
def test_damaged_phantom_is_repaired_to_the_same_centre_line(tmp_path):
    """Flipped, duplicated and degenerate faces and a loose fragment added to the real phantom."""
    import trimesh

    from jaxcath.meshes.io import read_mesh

    v, f = read_mesh(CATHSIM)
    rng = np.random.default_rng(0)
    f = f.copy()
    flip = rng.random(len(f)) < 0.1
    f[flip] = f[flip][:, ::-1]
    dup = f[rng.choice(len(f), 50, replace=False)]
    degenerate = np.column_stack([f[:20, 0], f[:20, 0], f[:20, 1]])
    frag_v = trimesh.creation.icosphere(subdivisions=1, radius=0.002).vertices + [0.3, 0.3, 0.3]
    frag_f = trimesh.creation.icosphere(subdivisions=1).faces + len(v)
    damaged = tmp_path / "damaged.ply"
    trimesh.Trimesh(np.vstack([v, frag_v]), np.vstack([f, dup, degenerate, frag_f]), process=False).export(damaged)
    lines = {}
    for name, path in (("clean", CATHSIM), ("damaged", damaged)):
        out = tmp_path / f"{name}.csv"
        rc, stdout, err = run_cli(["centerline", str(path), "-o", str(out)])
        assert rc == 0, err
        lines[name] = _read_cl(out)
        if name == "damaged":
            assert "degenerate" in stdout and "duplicate" in stdout, stdout
    assert _mean_dist(lines["damaged"], lines["clean"]) < 0.5


@needs_data
@pytest.mark.slow
def test_synthaorta_with_its_ends_cut_open_is_capped(tmp_path):
    """Remove the flat end faces of a SynthAorta surface (a segmentation open at the vessel ends):
    repair caps them again and the extracted centre line still follows the skeleton."""
    import trimesh

    from jaxcath.anatomy.synthaorta import read_synthaorta

    sa = read_synthaorta(SYNTH, 2)
    m = trimesh.Trimesh(sa.vertices, sa.faces, process=False)
    deg = np.bincount(sa.skeleton_edges.ravel(), minlength=len(sa.skeleton))
    leaves = sa.skeleton[deg == 1]  # the 5 vessel ends
    assert len(leaves) == 5
    keep = np.ones(len(sa.faces), bool)
    for facet in m.facets:  # a flat end disc is one facet whose centre is a skeleton leaf
        c = m.triangles_center[facet].mean(axis=0)
        if np.linalg.norm(leaves - c, axis=1).min() < 3.0:
            keep[facet] = False
    opened = tmp_path / "opened.stl"
    trimesh.Trimesh(sa.vertices, sa.faces[keep], process=False).export(opened)
    out = tmp_path / "cl.csv"
    rc, stdout, err = run_cli(["centerline", str(opened), "-o", str(out)])
    assert rc == 0, err
    assert "capped 5 open ends" in stdout, stdout
    p = _read_cl(out)
    assert _mean_dist(p, sa.main_path) < 1.5
    assert np.linalg.norm(p[-1] - sa.main_path[-1]) < 5  # the same valve end


def _tube_in_metres(path: Path) -> Path:
    import trimesh

    trimesh.creation.cylinder(radius=0.012, height=0.3, sections=48).export(path)
    return path


def test_centre_line_takes_the_mesh_units(tmp_path):
    """A mesh and its centre line both in metres: the centre line is scaled like the mesh."""
    from jaxcath.anatomy.load import load_anatomy
    from jaxcath.config import load_config

    mesh = _tube_in_metres(tmp_path / "tube_m.stl")
    cl = tmp_path / "cl_m.csv"
    np.savetxt(
        cl,
        np.column_stack([np.zeros(30), np.zeros(30), np.linspace(-0.14, 0.14, 30)]),
        delimiter=",",
        header="x,y,z",
        comments="",
    )
    a = load_anatomy(load_config(None, [f"aorta.mesh={mesh}", f"aorta.centerline={cl}"]).aorta)
    assert a.centerline_length_mm == pytest.approx(280.0, abs=1.0)
    assert "metres" in " ".join(a.notes)


def _tube_obj(path: Path, per_mm: float) -> Path:
    """The 300-mm tube of :func:`_tube_stl` in another unit (``per_mm`` units per mm), as an
    OBJ of float64 coordinates."""
    import trimesh

    m = trimesh.creation.cylinder(radius=12.0, height=300.0, sections=48)
    lines = ["v {:.17g} {:.17g} {:.17g}".format(*p) for p in m.vertices * per_mm]
    path.write_text("\n".join(lines + ["f {} {} {}".format(*(t + 1)) for t in m.faces]) + "\n")
    return path


def test_a_mesh_in_cm_or_inches_loads_equal_to_mm(tmp_path, no_compile):
    """Issue 22, finding 8: aorta.units=cm|in and centerline --units cm|in scale the mesh (and
    its centre line) to mm; auto, which decides between mm and m, names them in one line."""
    import typing

    from jaxcath.anatomy.load import load_anatomy
    from jaxcath.config import AortaConfig, load_config
    from jaxcath.meshes.io import UNIT_MM

    assert typing.get_args(typing.get_type_hints(AortaConfig)["units"]) == ("auto", *UNIT_MM)  # one table
    seeds = ["aorta.start=0,0,-140", "aorta.end=0,0,140"]
    ref = load_anatomy(load_config(None, [f"aorta.mesh={_tube_obj(tmp_path / 'mm.obj', 1.0)}", *seeds]).aorta)
    for unit, per_mm in (("cm", 0.1), ("in", 1 / 25.4)):
        mesh = _tube_obj(tmp_path / f"{unit}.obj", per_mm)
        a = load_anatomy(load_config(None, [f"aorta.mesh={mesh}", f"aorta.units={unit}", *seeds]).aorta)
        np.testing.assert_allclose(a.vertices, ref.vertices, atol=1e-9)
        np.testing.assert_array_equal(a.faces, ref.faces)
        # the same line, up to which of the symmetric tube's tied voxel paths 1e-15 mm picks
        np.testing.assert_allclose(a.centerline, ref.centerline, atol=0.2)
        assert f"units given as {unit}" in a.notes[0]
        # the centre line given in the file's units is scaled like the mesh
        cl = tmp_path / f"cl_{unit}.csv"
        np.savetxt(cl, ref.centerline * per_mm, delimiter=",", header="x,y,z", comments="")
        b = load_anatomy(
            load_config(None, [f"aorta.mesh={mesh}", f"aorta.units={unit}", f"aorta.centerline={cl}"]).aorta
        )
        np.testing.assert_allclose(b.centerline, ref.centerline, atol=1e-6)
        for u, m in ((unit, mesh), ("mm", tmp_path / "mm.obj")):
            rc, stdout, err = run_cli(
                [
                    "centerline",
                    str(m),
                    "--units",
                    u,
                    "--start",
                    "0",
                    "0",
                    "-140",
                    "--end",
                    "0",
                    "0",
                    "140",
                    "-o",
                    str(tmp_path / f"{u}_cl.csv"),
                ]
            )
            assert rc == 0, err
        np.testing.assert_allclose(_read_cl(tmp_path / f"{unit}_cl.csv"), _read_cl(tmp_path / "mm_cl.csv"), atol=0.2)
        rc, _, err = run_cli(["sweep", f"aorta.mesh={mesh}", *seeds, f"output.root={tmp_path / 'o'}"])
        assert rc == 2 and err.count("\n") == 1 and "pass aorta.units=cm|in" in err and f"{unit}.obj" in err, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_reversed_centre_line_is_turned_around(tmp_path):
    """A centre line given from the root (as VMTK writes it) is reversed, with a note."""
    if not SYNTH.is_dir():
        pytest.skip("SynthAorta data not found")
    from jaxcath.anatomy.load import load_anatomy
    from jaxcath.anatomy.synthaorta import read_synthaorta
    from jaxcath.config import load_config

    skel = read_synthaorta(SYNTH, 1).main_path
    rev = tmp_path / "rev.csv"
    np.savetxt(rev, skel[::-1], delimiter=",", header="x,y,z", comments="")
    a = load_anatomy(load_config(None, [f"aorta.mesh=synthaorta:{SYNTH}#1", f"aorta.centerline={rev}"]).aorta)
    assert np.linalg.norm(a.centerline[0] - skel[0]) < 1.0  # access end first again
    assert any("reversed" in n for n in a.notes), a.notes
    fwd = tmp_path / "fwd.csv"
    np.savetxt(fwd, skel, delimiter=",", header="x,y,z", comments="")
    a = load_anatomy(load_config(None, [f"aorta.mesh=synthaorta:{SYNTH}#1", f"aorta.centerline={fwd}"]).aorta)
    assert np.linalg.norm(a.centerline[0] - skel[0]) < 1.0 and any("order given" in n for n in a.notes)


def _write_bad(tmp_path, kind):
    if kind == "zero-length":
        p = tmp_path / "same.csv"
        p.write_text("x,y,z\n" + "1,2,3\n" * 6)
    elif kind == "huge-field":
        p = tmp_path / "huge.csv"
        p.write_text('x,y,z\n"' + "1" * 200_000 + '",2,3\n')
    return p


@pytest.mark.parametrize("kind, fragment", [("zero-length", "mm long"), ("huge-field", "CSV")])
def test_more_bad_centre_lines(tmp_path, no_compile, kind, fragment):
    mesh = _tube_stl(tmp_path / "tube.stl")
    bad = _write_bad(tmp_path, kind)
    rc, _, err = run_cli(["sweep", f"aorta.mesh={mesh}", f"aorta.centerline={bad}", f"output.root={tmp_path / 'o'}"])
    assert rc == 2 and err.count("\n") == 1 and bad.name in err and fragment in err, err
    assert not (tmp_path / "o").exists()


def test_synthaorta_in_metres_is_rejected_as_too_large(tmp_path, no_compile):
    if not SYNTH.is_dir():
        pytest.skip("SynthAorta data not found")
    rc, _, err = run_cli(
        ["sweep", f"aorta.mesh=synthaorta:{SYNTH}#1", "aorta.units=m", f"output.root={tmp_path / 'o'}"]
    )
    assert rc == 2 and err.count("\n") == 1 and "too large" in err, err


def test_centerline_command_output_checks(tmp_path, monkeypatch):
    mesh = _tube_stl(tmp_path / "tube.stl")
    (tmp_path / "dir.csv").mkdir()
    rc, _, err = run_cli(["centerline", str(mesh), "-o", str(tmp_path / "dir.csv")])
    assert rc == 2 and "directory" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.csv", "tube.stl"]  # no temporary left
    rc, _, err = run_cli(["centerline", str(mesh), "--start", "0", "0", "-140"])
    assert rc == 2 and "go together" in err
    monkeypatch.chdir(tmp_path)
    rc, stdout, err = run_cli(["centerline", str(mesh), "--start", "0", "0", "-140", "--end", "0", "0", "140"])
    assert rc == 0, err
    assert (tmp_path / "tube_centerline.csv").is_file()


@pytest.mark.slow
def test_sweep_on_a_seeded_tube_mesh(tmp_path):
    """aorta.start/end seed the extraction inside a sweep; the run folder records it."""
    mesh = _tube_stl(tmp_path / "tube.stl")
    root = tmp_path / "outputs"
    rc, stdout, err = run_cli(
        [
            "sweep",
            *SMALL_OVERRIDES,
            f"aorta.mesh={mesh}",
            "aorta.start=0,0,140",
            "aorta.end=0,0,-140",
            f"output.root={root}",
            "output.run_id=t",
            "output.figures=false",
        ]
    )
    assert rc == 0, err
    cl = np.loadtxt(root / "t" / "aorta_centerline.csv", delimiter=",", skiprows=1)
    assert cl[0, 2] > 130 and cl[-1, 2] < -130  # from the start seed to the end seed
    man = json.loads((root / "t" / "manifest.json").read_text())
    assert man["aorta_source"] == str(mesh) and any("seed" in n for n in man["aorta_notes"])
    assert man["status_counts"]["non_finite"] == 0 and man["status_counts"]["infeasible"] == 0
