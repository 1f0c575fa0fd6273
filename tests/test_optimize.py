"""``jaxcath optimize``: the projection onto the design, the starts, and one small run whose
files are checked against each other (every reported value is exactly the named design's)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxcath.config import load_config
from jaxcath.study.optimize import design_named, project_lengths, starting_lengths, topology

JAXCATH = Path(sys.executable).parent / "jaxcath"


def test_project_lengths_box_and_intrusion():
    cfg = load_config(None, [])
    d = cfg.design
    rng = np.random.default_rng(0)
    for top in ("mvif", "mmvif", "vmif", "mvmif"):
        n = top.count("m")
        for _ in range(50):
            x = project_lengths(top, rng.uniform(-20, 140, n), cfg)
            assert np.all(x >= d.length_min_mm - 1e-9) and np.all(x <= d.length_max_mm + 1e-9)
            c = design_named(top, x, cfg)
            assert c.distal_length_mm < d.intrusion_limit_mm, (top, x)
    # inside the design already: unchanged
    assert np.allclose(project_lengths("mvmif", np.array([33.3, 12.0]), cfg), [33.3, 12.0])
    # vmif: the distal actuator alone is limited to 75 - 0.2 - (2 spacers + ivus + force) = 29.8 mm
    assert project_lengths("vmif", np.array([60.0]), cfg)[0] == pytest.approx(29.8)


def test_names_and_starts():
    cfg = load_config(None, ["optimize.starts=3"])
    assert design_named("mvmif", [23.44, 11.16], cfg).name == "mvmif-23.4-11.2"
    assert topology("mvmif-23.4-11.2") == "mvmif"
    names = np.array(["mvif-10", "mvif-20", "mvif-30", "vmif-10", "mmvif-10-20"])
    obj = np.array([0.3, 0.1, np.nan, 0.2, 0.5])
    st = starting_lengths(names, obj, cfg)
    assert set(st) == {"mvif", "vmif", "mmvif"} and all(len(v) == 3 for v in st.values())
    assert [list(x) for x in st["mvif"][:2]] == [[20.0], [10.0]]  # best grid designs first
    assert len({tuple(x) for x in st["vmif"]}) == 3  # spread starts never repeat


@pytest.fixture(scope="module")
def optimize_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("opt")
    argv = [
        "optimize",
        "design.max_actuators=1",
        "design.length_step_mm=40",
        "optimize.steps=2",
        "optimize.starts=2",
        "output.progress=false",
        f"output.root={root}",
        "output.run_id=opt",
    ]
    # a subprocess: the command turns on JAX's float64 mode, global state this test process keeps
    proc = subprocess.run([str(JAXCATH)] + argv, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.returncode, root / "opt", proc.stdout


@pytest.mark.slow
def test_optimize_folder(optimize_run):
    rc, run, _ = optimize_run
    assert rc == 0
    assert {p.name for p in run.iterdir()} == {
        "optimized.csv",
        "optimized.png",
        "trace.npz",
        "scores.csv",
        "config.toml",
        "manifest.json",
    }
    with open(run / "optimized.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == [
        "topology",
        "name",
        "lengths_mm",
        "d_p",
        "theta_rad",
        "objective",
        "grid_name",
        "grid_d_p",
        "grid_theta_rad",
        "grid_objective",
        "note",
    ]
    assert {r["topology"] for r in rows} == {"mvif", "vmif"}
    man = json.loads((run / "manifest.json").read_text())
    assert man["provenance"]["command"].startswith("jaxcath optimize") and "git" in man["provenance"]
    d_ref, t_ref = man["d_ref_mm"][0], man["theta_ref_rad"][0]
    a, b = man["alpha"], man["beta"]
    with open(run / "scores.csv") as fh:
        grid = {r["name"]: r for r in csv.DictReader(fh)}
    assert d_ref == pytest.approx(max(float(r["d_p"]) for r in grid.values() if r["rank"]))
    for r in rows:
        # the grid columns are exactly that grid design's, and its objective has fixed normalisers
        g = grid[r["grid_name"]]
        assert float(r["grid_d_p"]) == pytest.approx(float(g["d_p"]), rel=1e-5, abs=1e-9)
        assert float(r["grid_objective"]) == pytest.approx(
            a * float(g["d_p"]) / d_ref + b * float(g["theta_rad"]) / t_ref, rel=1e-5
        )
        assert float(r["objective"]) == pytest.approx(
            a * float(r["d_p"]) / d_ref + b * float(r["theta_rad"]) / t_ref, rel=1e-5
        )
        assert r["name"].startswith(r["topology"] + "-") and r["name"].split("-", 1)[1] == r["lengths_mm"]
        if float(r["objective"]) > float(r["grid_objective"]) * (1 + 1e-4):
            assert "worse" in r["note"] and "grid design stays" in r["note"]
    tr = np.load(run / "trace.npz")
    assert tr["objective"].shape == (3, 4) and np.all(np.isfinite(tr["objective"]))
    lengths = tr["lengths_mm"][..., 0]
    assert np.all((lengths >= 10 - 1e-9) & (lengths <= 90 + 1e-9))


def test_exact_objective_is_eq11_with_fixed_normalisers():
    """exact_objective goes through study.score.score_of: against a numpy twin, per patient."""
    from types import SimpleNamespace

    from jaxcath.study.optimize import exact_objective

    rng = np.random.default_rng(6)
    d, t = rng.uniform(0, 20, (5, 2)), rng.uniform(0, 2, (5, 2))
    ranked = np.array([True, True, False, True, True])
    results = [SimpleNamespace(scores=SimpleNamespace(ranked=ranked, d_p=d[:, p], theta=t[:, p])) for p in range(2)]
    refs = [(25.0, 2.5), (18.0, 1.9)]
    for how, agg in (("mean", np.mean), ("worst", np.max)):
        obj, dd, tt = exact_objective(results, refs, 0.7, 0.3, how)
        twin = 0.7 * d / np.array([25.0, 18.0]) + 0.3 * t / np.array([2.5, 1.9])
        np.testing.assert_allclose(obj[ranked], agg(twin, axis=1)[ranked], rtol=1e-14)
        assert np.isnan(obj[2]) and np.isnan(dd[2]).all() and np.isnan(tt[2]).all()


@pytest.mark.slow
def test_answers_are_a_plain_sweeps(optimize_run):
    """Issue 24: every answer's d_p and theta (and its grid design's) are what ``jaxcath sweep``
    of the run's config.toml with ``design.only=<name>`` reports, to 1e-4 (relative, or absolute
    near 0), although the optimisation fitted without the polish; the files and log say so."""
    _, run, stdout = optimize_run
    line = "re-evaluated as `jaxcath sweep` would: "
    assert line in stdout and line in (run / "config.toml").read_text().splitlines()[0]
    man = json.loads((run / "manifest.json").read_text())
    assert man["re_evaluation"].startswith(line) and "fit.polish_iterations=2" in man["re_evaluation"]
    assert man["optimisation_fit"] == {"distance": "segment", "polish_iterations": 0}
    cfg = load_config(run / "config.toml", [])  # the user's config: the defaults, polish included
    assert cfg.fit.polish_iterations == load_config(None, []).fit.polish_iterations > 0
    with open(run / "optimized.csv") as fh:
        rows = list(csv.DictReader(fh))
    want = {}
    for r in rows:
        assert "as `jaxcath sweep` gives them" in r["note"]
        want[r["name"]] = (r["d_p"], r["theta_rad"])
        want[r["grid_name"]] = (r["grid_d_p"], r["grid_theta_rad"])
    assert len(want) >= 2
    # each design swept alone, as `jaxcath sweep` runs it (study.sweep.run_sweep after the CLI's
    # runtime.setup: its XLA flags; this process has JAX's defaults), in one subprocess
    script = (
        "import dataclasses, json, sys\n"
        "from jaxcath import runtime\n"
        "runtime.setup()\n"
        "from jaxcath.config import load_config\n"
        "from jaxcath.study.sweep import run_sweep\n"
        "cfg = load_config(sys.argv[1], ['output.progress=false'])\n"
        "out = {}\n"
        "for n in sys.argv[2:]:\n"
        "    s = run_sweep(dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, only=n))).scores\n"
        "    out[n] = [float(s.d_p[0]), float(s.theta[0])]\n"
        "print(json.dumps(out))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", script, str(run / "config.toml"), *want],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    swept = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, (d_p, theta) in want.items():
        assert float(d_p) == pytest.approx(swept[name][0], rel=1e-4, abs=1e-4), name
        assert float(theta) == pytest.approx(swept[name][1], rel=1e-4, abs=1e-4), name


def test_re_evaluation_line_names_both_fits():
    import dataclasses

    from jaxcath.study.optimize import re_evaluation_line

    cfg = load_config(None, [])
    line = re_evaluation_line(cfg, dataclasses.replace(cfg.fit, polish_iterations=0))
    assert line.startswith("re-evaluated as `jaxcath sweep` would: fit.distance=segment fit.polish_iterations=2")
    assert f"penetration.distance={cfg.penetration.distance}" in line
    assert line.endswith("; the optimisation's fits: fit.polish_iterations=0")
    assert "optimisation" not in re_evaluation_line(cfg)


def test_refit_every_is_gone(tmp_path):
    """``optimize.refit_every`` was documented and never read: an override of it is refused with
    the reason; a file that has it (every earlier run folder's config.toml) loads, with a warning."""
    from jaxcath.errors import JaxcathError

    with pytest.raises(JaxcathError, match="optimize.refit_every' .removed: it was never read"):
        load_config(None, ["optimize.refit_every=5"])
    old = tmp_path / "old.toml"
    old.write_text("[optimize]\nrefit_every = 5\nsteps = 7\n")
    with pytest.warns(FutureWarning, match="'optimize.refit_every' ignored .removed"):
        assert load_config(old, []).optimize.steps == 7
