"""Cohorts: several patients in one batched solve give each patient's own sweep result, and the
cohort table picks by the worst case."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import SMALL_OVERRIDES
from helpers import run_cli

from jaxcath import cli
from jaxcath.errors import JaxcathError
from jaxcath.study.cohort import cohort_table, expand_patients


@pytest.fixture(scope="module")
def cohort_run(tmp_path_factory, small_run):
    root = tmp_path_factory.mktemp("cohort") / "outputs"
    rc, out, err = run_cli(
        [
            "cohort",
            *SMALL_OVERRIDES,
            f"output.root={root}",
            "output.run_id=c",
            "output.figures=false",
            "--patients",
            "builtin:0",
            "builtin:1",
        ]
    )
    assert rc == 0, err
    return root / "c", out


def test_cohort_folder_holds_each_patient_and_the_table(cohort_run):
    folder, stdout = cohort_run
    assert sorted(p.name for p in folder.iterdir()) == ["builtin-0", "builtin-1", "cohort.csv", "cohort.json"]
    for p in ("builtin-0", "builtin-1"):
        assert (folder / p / "scores.csv").is_file() and (folder / p / "manifest.json").is_file()
    rows = list(csv.DictReader(open(folder / "cohort.csv")))
    assert len(rows) == 3
    for r in rows:
        s = [float(r["score_builtin-0"]), float(r["score_builtin-1"])]
        assert float(r["worst_score"]) == pytest.approx(max(s), rel=1e-5)
        assert float(r["mean_score"]) == pytest.approx(np.mean(s), rel=1e-5)
    worst = [float(r["worst_score"]) for r in rows]
    assert worst == sorted(worst)  # ordered by the worst case
    assert rows[0]["pick"] == "1" and sum(r["pick"] == "1" for r in rows) == 1
    summary = json.loads((folder / "cohort.json").read_text())
    assert summary["pick"]["name"] == rows[0]["name"]
    assert "pick for the whole cohort" in stdout


def test_cohort_patient_equals_its_own_sweep(cohort_run, small_run):
    """Batching two patients into the same lanes changes nothing for either of them."""
    folder, _ = cohort_run
    z_alone = np.load(small_run.folder / "trajectories.npz")
    z_cohort = np.load(folder / "builtin-0" / "trajectories.npz")
    np.testing.assert_array_equal(z_alone["position_index"], z_cohort["position_index"])
    np.testing.assert_allclose(z_cohort["objective"], z_alone["objective"], rtol=1e-3, atol=1e-3)
    a = {r["name"]: float(r["score"]) for r in csv.DictReader(open(small_run.folder / "scores.csv"))}
    b = {r["name"]: float(r["score"]) for r in csv.DictReader(open(folder / "builtin-0" / "scores.csv"))}
    assert a.keys() == b.keys()
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-3, abs=1e-4)


def _fake(name, scores):
    s = np.asarray(scores, float)
    order = np.argsort(np.where(np.isfinite(s), s, np.inf), kind="stable")
    rank = np.empty(len(s), int)
    rank[order] = np.arange(1, len(s) + 1)
    scores = SimpleNamespace(score=s, rank=rank, positions=np.ones(len(s), int))
    return SimpleNamespace(
        aorta=SimpleNamespace(name=name), scores=scores, batch=SimpleNamespace(names=np.array(["a", "b", "c", "d"]))
    )


def test_pick_is_the_best_worst_case_not_the_best_mean():
    # b has the best mean (0.3) but a bad worst case (0.55); c is never best but worst-case 0.4;
    # d cannot be taken by patient 2 (no score) and is never picked
    res = [_fake("p1", [0.5, 0.05, 0.4, 0.0]), _fake("p2", [0.6, 0.55, 0.35, np.nan])]
    t = cohort_table(res)
    assert t.names[t.pick] == "c"
    np.testing.assert_allclose(t.worst[:3], [0.6, 0.55, 0.4])
    np.testing.assert_allclose(t.mean[:3], [0.55, 0.3, 0.375])
    assert not t.complete[3] and list(t.order[:3]) == [2, 1, 0]


def test_a_failed_patient_is_a_column_of_empty_scores_left_out_of_the_pick():
    from jaxcath.study.cohort import FailedPatient, failed_warning

    res = [
        _fake("p1", [0.5, 0.05, 0.4, 0.0]),
        FailedPatient("p2", "p2.stl", "p2.stl: truncated binary STL"),
        _fake("p3", [0.6, 0.55, 0.35, np.nan]),
    ]
    t = cohort_table(res)
    assert t.patients == ["p1", "p2", "p3"] and list(t.failed) == [False, True, False]
    assert list(t.left_out) == [False, True, False] and np.isnan(t.score[:, 1]).all()
    assert t.names[t.pick] == "c"  # as without p2 (test_pick_is_the_best_worst_case_not_the_best_mean)
    assert "1 of 3 patients could not be loaded" in failed_warning(res) and "p2.stl: truncated" in failed_warning(res)
    assert failed_warning(res[:1]) == ""


def test_expand_patients(tmp_path):
    for n in ("b.stl", "a.vtp", "notes.txt"):
        (tmp_path / n).write_text("x")
    assert expand_patients([str(tmp_path)]) == [str(tmp_path / "a.vtp"), str(tmp_path / "b.stl")]
    assert expand_patients(["builtin", "builtin:3"]) == ["builtin", "builtin:3"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(JaxcathError, match="no mesh files"):
        expand_patients([str(tmp_path / "empty")])


def test_cohort_bad_patient_is_one_line_and_no_folder(tmp_path, capsys):
    root = tmp_path / "out"
    rc = cli.main(["cohort", f"output.root={root}", "--patients", "builtin", str(tmp_path / "missing.stl")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "missing.stl" in err, err
    assert not root.exists() or not any(root.iterdir())


def test_second_patient_equals_its_own_sweep(cohort_run, tmp_path):
    """builtin-1 sits after builtin-0 in the stacked centre lines (a non-zero offset)."""
    from jaxcath.config import load_config
    from jaxcath.study.sweep import run_sweep

    folder, _ = cohort_run
    cfg = load_config(None, [*SMALL_OVERRIDES, "aorta.mesh=builtin:1"])
    alone = run_sweep(cfg)
    z = np.load(folder / "builtin-1" / "trajectories.npz")
    np.testing.assert_array_equal(np.sort(z["position_index"][z["valid"]]), np.sort(alone.j))
    b = {r["name"]: float(r["score"]) for r in csv.DictReader(open(folder / "builtin-1" / "scores.csv"))}
    for i, name in enumerate(alone.batch.names):
        assert b[name] == pytest.approx(alone.scores.score[i], rel=1e-3, abs=1e-4)
    # each patient's config.toml names its own anatomy, so it reruns that patient alone
    assert 'mesh = "builtin:1"' in (folder / "builtin-1" / "config.toml").read_text()


def test_patient_names_are_distinct():
    from jaxcath.study.cohort import patient_names

    assert patient_names(["d/a-2.stl", "d/a.obj", "d/a.stl", "x/cohort.csv.stl"]) == ["a-2", "a", "a-3", "cohort.csv-2"]
    assert patient_names(["builtin", "builtin:2", "synthaorta:/x#1"]) == ["builtin", "builtin-2", "synthaorta-1"]


def test_expand_synthaorta_folder_with_a_hash_in_its_path(tmp_path):
    ds = tmp_path / "run#3" / "SA"
    for d in ("MeshNodes", "SkeletonData", "ConnectivityMatrices"):
        (ds / d).mkdir(parents=True)
    for n in (2, 1):
        (ds / "MeshNodes" / f"MeshNodes_{n}.bin").write_bytes(b"")
    assert expand_patients([f"synthaorta:{ds}"]) == [f"synthaorta:{ds}#1", f"synthaorta:{ds}#2"]
    folder = tmp_path / "builtin_cases"
    folder.mkdir()
    (folder / "p.stl").write_text("x")
    assert expand_patients([str(folder)]) == [str(folder / "p.stl")]


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--patients", "builtin", "builtin:1", "fit.iterations=3"], "put overrides before --patients"),
        (["aorta.start=0,0,0", "aorta.end=1,1,1", "--patients", "builtin", "builtin:1"], "is for one anatomy"),
    ],
)
def test_cohort_usage_errors(tmp_path, capsys, args, fragment):
    root = tmp_path / "out"
    rc = cli.main(["cohort", f"output.root={root}", *args])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and fragment in err, err
    assert not root.exists() or not any(root.iterdir())


def _short_aorta():
    """A closed tube with a 60 mm centre line: shorter than every catheter of the small run."""
    import trimesh

    from jaxcath.anatomy import Aorta

    tube = trimesh.creation.cylinder(radius=12.0, height=70.0, sections=48)
    z = np.linspace(-30.0, 30.0, 16)
    return Aorta(tube.vertices, tube.faces, np.column_stack([0 * z, 0 * z, z]), "short", source="short.stl")


def test_a_short_patient_gets_empty_scores_and_the_cohort_goes_on(tmp_path, small_run):
    """Issue 12, item 4: no positions for a patient is a note, not the end of the cohort."""
    from jaxcath.anatomy import builtin_aorta
    from jaxcath.commands.cohort_folder import write_cohort
    from jaxcath.config import load_config
    from jaxcath.study.sweep import run_study

    cfg = load_config(None, list(SMALL_OVERRIDES))
    results = run_study(cfg, [builtin_aorta(spacing_mm=6.0), _short_aorta()])
    short = results[1]
    assert short.n_problems == 0 and not short.scores.ranked.any()
    assert "shorter than every catheter" in short.aorta.notes[-1]
    t = cohort_table(results)
    assert list(t.left_out) == [False, True] and t.complete.all() and t.pick >= 0
    np.testing.assert_allclose(t.worst, results[0].scores.score)  # the pick is the first patient's best
    folder = write_cohort(results, tmp_path, "c", figures=True)
    rows = list(csv.DictReader(open(folder / "cohort.csv")))
    assert all(r["score_short"] == "" and r["rank_short"] == "" for r in rows)
    assert rows[0]["pick"] == "1" and rows[0]["name"] == results[0].batch.names[np.argmin(results[0].scores.rank)]
    summary = json.loads((folder / "cohort.json").read_text())
    assert any("short" in n and "left out" in n for n in summary["notes"])
    assert [p["left_out"] for p in summary["patients"]] == [False, True]
    assert (folder / "short" / "scores.csv").is_file() and (folder / "cohort.png").is_file()


def test_a_cohort_of_only_short_patients_is_one_line(small_run):
    from jaxcath.config import load_config
    from jaxcath.study.sweep import run_study

    with pytest.raises(JaxcathError, match="shorter than every catheter"):
        run_study(load_config(None, list(SMALL_OVERRIDES)), [_short_aorta(), _short_aorta()])


def _truncated_stl(path):
    """A binary STL cut off mid-triangle (a download or copy that stopped)."""
    import trimesh

    data = trimesh.creation.cylinder(radius=12.0, height=200.0, sections=32).export(file_type="stl")
    path.write_bytes(data[: 84 + 50 * 40 + 17])
    return path


ONE_CONFIG = [*SMALL_OVERRIDES, "design.only=vmif-10"]


def test_a_patient_that_cannot_be_loaded_is_reported_and_the_cohort_goes_on(tmp_path, small_run):
    """Issue 22, finding 6: every mesh is loaded before anything is solved; the bad one gets
    empty scores and its reason, the patients after it are solved, exit status 3."""
    bad = _truncated_stl(tmp_path / "bad.stl")
    root = tmp_path / "out"
    rc, stdout, stderr = run_cli(
        [
            "cohort",
            *ONE_CONFIG,
            f"output.root={root}",
            "output.run_id=c",
            "output.figures=false",
            "--patients",
            "builtin:0",
            str(bad),
            "builtin:1",
        ]
    )
    assert rc == 3, stderr
    assert stderr.count("\n") == 1 and "bad.stl" in stderr and "truncated binary STL" in stderr, stderr
    # the first pass loads every patient before the first is solved
    assert stdout.index("cannot be loaded") < stdout.index("2 of 3 patients loaded") < stdout.index("patient 1 of 3")
    folder = root / "c"
    assert sorted(p.name for p in folder.iterdir()) == ["builtin-0", "builtin-1", "cohort.csv", "cohort.json"]
    rows = list(csv.DictReader(open(folder / "cohort.csv")))
    assert len(rows) == 1 and rows[0]["score_bad"] == "" and rows[0]["rank_bad"] == ""
    assert rows[0]["score_builtin-1"] != "" and rows[0]["pick"] == "1"
    summary = json.loads((folder / "cohort.json").read_text())
    failed = summary["patients"][1]
    assert failed["name"] == "bad" and failed["left_out"] and "truncated binary STL" in failed["error"]
    assert summary["patients_failed"] == 1 and any(n.startswith("bad: could not be loaded") for n in summary["notes"])
    # issue 27: each patient's loading time is recorded (it was 0.0)
    for p in ("builtin-0", "builtin-1"):
        assert json.loads((folder / p / "manifest.json").read_text())["timings_s"]["aorta"] > 0
    assert summary["timings_s"]["aorta"] > 0


def test_cohort_on_error_stop_ends_before_anything_is_solved(tmp_path, monkeypatch, capsys):
    import jaxcath.study.sweep as sweep_mod
    from jaxcath.config import load_config
    from jaxcath.study.cohort import run_cohort

    def never(*a, **k):
        raise AssertionError("a patient was solved")

    monkeypatch.setattr(sweep_mod, "run_sweep", never)
    bad = _truncated_stl(tmp_path / "bad.stl")
    root = tmp_path / "out"
    rc = cli.main(
        [
            "cohort",
            *ONE_CONFIG,
            "cohort.on_error=stop",
            f"output.root={root}",
            "--patients",
            "builtin:0",
            str(bad),
            "builtin:1",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "cohort patient 2 of 3 (" in err and "bad.stl: truncated binary STL" in err and "nothing was solved" in err
    assert not root.exists() or not any(root.iterdir())
    # every patient unreadable: one line, whatever cohort.on_error says
    rc = cli.main(["cohort", *ONE_CONFIG, f"output.root={root}", "--patients", str(bad), str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "no patient of the cohort could be loaded" in err, err
    # the library's in-memory cohort loads every patient first too
    with pytest.raises(JaxcathError, match="cohort patient 2 of 2 .*truncated binary STL"):
        run_cohort(load_config(None, [*ONE_CONFIG, "cohort.on_error=stop"]), ["builtin:0", str(bad)])
