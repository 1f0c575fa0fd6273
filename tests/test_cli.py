"""Command-line errors: exit status 2, one ``jaxcath: error: ...`` line naming the key, no
traceback, no run folder. None of these runs a sweep: the solver's compilation is booby-trapped."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxcath import cli

JAXCATH = Path(sys.executable).parent / "jaxcath"  # the console script of this virtualenv
DEFAULT_TOML = Path(__file__).resolve().parents[1] / "configs" / "default.toml"


def _check_error(rc, out, err, root: Path, *fragments):
    assert rc == 2
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err  # exactly one line
    assert err.startswith("jaxcath: error: ")
    assert "Traceback" not in err
    for f in fragments:
        assert f in err, (f, err)
    assert not root.exists() or not any(root.iterdir()), "a run folder (or .tmp) was created"


def _run_main(capsys, argv):
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


BAD_OVERRIDES = [
    # (override, fragments that the message must contain)
    ("fit.iteraions=3", ["fit.iteraions", "fit.iterations"]),
    ("score.alpha=abc", ["score.alpha", "abc"]),
    ("score.alpha=nan", ["score.alpha"]),
    ("score.alpha=inf", ["score.alpha"]),
    ("score.alpha=-1", ["score.alpha"]),
    ("design.max_actuators=0", ["design.max_actuators"]),
    ("design.max_actuators=1.5", ["design.max_actuators"]),
    ("fit.dtype=float16", ["fit.dtype", "float16", "float32"]),
    ("fit.distance=euclid", ["fit.distance"]),
    ("output.figures=maybe", ["output.figures"]),
    ("fit=3", ["fit"]),
    ("design.only=nosuch-10", ["design.only", "nosuch-10"]),
    ("design.only=mvif-20,mvif-95", ["design.only", "mvif-95"]),
]


@pytest.mark.parametrize("override,fragments", BAD_OVERRIDES, ids=[o for o, _ in BAD_OVERRIDES])
def test_bad_override(capsys, tmp_path, no_compile, override, fragments):
    root = tmp_path / "out"
    rc, out, err = _run_main(capsys, ["sweep", override, f"output.root={root}"])
    _check_error(rc, out, err, root, *fragments)


def test_bad_override_after_config_file(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    rc, out, err = _run_main(capsys, ["sweep", str(DEFAULT_TOML), f"output.root={root}", "fit.iteraions=3"])
    _check_error(rc, out, err, root, "fit.iterations")


def test_override_without_equals_after_override(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    rc, out, err = _run_main(capsys, ["sweep", f"output.root={root}", "score.alpha=0.5", "fit.iterations"])
    _check_error(rc, out, err, root, "'fit.iterations'", "key=value")


def test_override_without_equals_after_config_file(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    rc, out, err = _run_main(capsys, ["sweep", str(DEFAULT_TOML), f"output.root={root}", "fit.iterations"])
    _check_error(rc, out, err, root, "'fit.iterations'", "key=value")


def test_lone_word_is_taken_as_a_config_file(capsys, tmp_path, monkeypatch, no_compile):
    # `jaxcath sweep fit.iterations` (first positional, no '='): argparse makes it the config file
    monkeypatch.chdir(tmp_path)
    rc, out, err = _run_main(capsys, ["sweep", "fit.iterations"])
    _check_error(rc, out, err, tmp_path / "outputs", "fit.iterations")


def test_missing_config_file(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    missing = tmp_path / "nope.toml"
    rc, out, err = _run_main(capsys, ["sweep", str(missing), f"output.root={root}"])
    _check_error(rc, out, err, root, str(missing), "not found")


@pytest.mark.parametrize(
    "text,fragments",
    [
        ("[fit]\niteraions = 3\n", ["fit.iteraions", "fit.iterations"]),  # unknown key in a table
        ("[fitt]\niterations = 3\n", ["fitt", "fit"]),  # unknown table
        ('[score]\nalpha = "abc"\n', ["score.alpha"]),  # bad value in a file
        ("fit = 3\n", ["fit", "table"]),  # a table given a value
        ("[design]\nmax_actuators = 7\n", ["design.max_actuators"]),  # out of range
    ],
    ids=["unknown-key", "unknown-table", "bad-value", "scalar-table", "range"],
)
def test_bad_config_file(capsys, tmp_path, no_compile, text, fragments):
    root = tmp_path / "out"
    path = tmp_path / "bad.toml"
    path.write_text(text)
    rc, out, err = _run_main(capsys, ["sweep", str(path), f"output.root={root}"])
    _check_error(rc, out, err, root, *fragments)


def test_config_file_not_toml(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    path = tmp_path / "broken.toml"
    path.write_text("[fit\niterations = = 3\n")
    rc, out, err = _run_main(capsys, ["sweep", str(path), f"output.root={root}"])
    _check_error(rc, out, err, root, str(path), "not valid TOML")


def test_config_file_not_utf8(capsys, tmp_path, no_compile):
    root = tmp_path / "out"
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    rc, out, err = _run_main(capsys, ["sweep", str(path), f"output.root={root}"])
    _check_error(rc, out, err, root, str(path))


@pytest.mark.parametrize(
    "override,fragment",
    [
        ("fit.iteraions=3", "fit.iterations"),
        ("design.only=nosuch-10", "design.only"),
    ],
)
@pytest.mark.slow
def test_console_script_one_line_no_traceback(tmp_path, override, fragment):
    """The installed ``jaxcath`` script, in a fresh interpreter."""
    assert JAXCATH.is_file()
    root = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    p = subprocess.run(
        [str(JAXCATH), "sweep", override, f"output.root={root}"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    _check_error(p.returncode, p.stdout, p.stderr, root, fragment)
    assert not (tmp_path / "outputs").exists()  # nor under the default root


def test_sweep_success_message(small_run):
    """The shared small sweep went through the CLI: exit 0, a summary on stdout, no error."""
    assert small_run.rc == 0
    assert "jaxcath: error" not in small_run.stderr and "Traceback" not in small_run.stderr
    size, *lines = small_run.stdout.splitlines()
    assert size.startswith("size: 3 configurations, ")  # printed before the work starts
    assert lines[0] == f"run folder: {small_run.folder}"
    assert lines[1].startswith("3 configurations, ")
    assert f"{small_run.result.n_problems} problems" in lines[1]
    assert lines[2].startswith("problem status: ") and "non-finite" in lines[2]
    assert len(lines) == 4 + 3  # header lines + one row per configuration
