"""Config files, dotted overrides and their errors."""

from pathlib import Path

import pytest

from jaxcath.config import SweepConfig, load_config, to_toml
from jaxcath.errors import JaxcathError

ROOT = Path(__file__).resolve().parents[1]


def test_default_file_equals_defaults():
    assert load_config(ROOT / "configs" / "default.toml") == SweepConfig()


def test_overrides_and_round_trip(tmp_path):
    cfg = load_config(
        None,
        [
            "design.max_actuators=1",
            "score.alpha=0.5",
            "output.figures=false",
            "design.only=vmif-20",
            "components.valve.length_mm=30",
        ],
    )
    assert cfg.design.max_actuators == 1 and cfg.score.alpha == 0.5 and cfg.output.figures is False
    assert cfg.components.valve.length_mm == 30.0 and cfg.design.only == "vmif-20"
    p = tmp_path / "c.toml"
    p.write_text(to_toml(cfg))
    assert load_config(p) == cfg


@pytest.mark.parametrize(
    "override,match",
    [
        ("fit.iteraions=3", "fit.iterations"),
        ("scor.alpha=1", "score.alpha"),
        ("score.alpha=abc", "score.alpha"),
        ("score.alpha=nan", "score.alpha"),
        ("design.max_actuators=0", "design.max_actuators"),
        ("design.max_actuators=1.5", "design.max_actuators"),
        ("fit.dtype=float16", "fit.dtype"),
        ("output.figures=maybe", "output.figures"),
        ("fit.starts=shape,blob", "fit.starts"),
        ("fit.starts=", "fit.starts"),
        ("score", "key=value"),
    ],
)
def test_bad_overrides_name_the_key(override, match):
    with pytest.raises(JaxcathError, match=match) as err:
        load_config(None, [override])
    assert "\n" not in str(err.value)


def test_bad_files(tmp_path):
    with pytest.raises(JaxcathError, match="not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[fit]\niteraions = 3\n")
    with pytest.raises(JaxcathError, match=r"bad.toml.*fit.iterations"):
        load_config(bad)
    bad.write_text("[fit\n")
    with pytest.raises(JaxcathError, match="not valid TOML"):
        load_config(bad)


def test_patient_config_file_sets_the_anatomy_keys():
    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "cathsim.toml")
    assert cfg.aorta.mesh.endswith("cathsim/low_tort.stl") and cfg.aorta.units == "auto"
    assert cfg.design == load_config().design  # everything else is the default study


# ------------------------------------------------------------------ issue 22, finding 9


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[design]\n\nmax_actuators = 1" + "0" * 5000 + "\n", "line 3: an integer of 5001 digits"),
        ("[score]\nalpha = 1" + "0" * 400 + "\n", "score.alpha must be finite"),
        ("[design]\nmax_actuators = 1" + "0" * 30 + "\n", "design.max_actuators"),
    ],
)
def test_huge_integers_are_one_short_line(tmp_path, text, fragment):
    path = tmp_path / "huge.toml"
    path.write_text(text)
    with pytest.raises(JaxcathError) as err:
        load_config(path)
    msg = str(err.value)
    assert fragment in msg and "huge.toml" in msg and "\n" not in msg and len(msg) < 300, msg


@pytest.mark.parametrize(
    "override", ["design.max_actuators=1" + "0" * 5000, "score.alpha=1" + "0" * 400, "fit.iterations=-" + "9" * 40]
)
def test_huge_numbers_as_overrides_are_one_short_line(override):
    with pytest.raises(JaxcathError) as err:
        load_config(None, [override])
    msg = str(err.value)
    assert override.split("=")[0] in msg and "\n" not in msg and len(msg) < 300, msg


def test_a_utf8_bom_is_accepted(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf[design]\r\nmax_actuators = 1\r\n")
    assert load_config(path) == load_config(None, ["design.max_actuators=1"])


def test_score_weights_not_summing_to_one_are_noted_not_normalised(capsys, tmp_path):
    """alpha + beta != 1 keeps eq. (11) as written (no normalisation) and says so."""
    assert load_config().score.note == ""
    cfg = load_config(None, ["score.alpha=0.7", "score.beta=0.5"])
    assert (cfg.score.alpha, cfg.score.beta) == (0.7, 0.5)
    assert "score.alpha + score.beta = 1.2, not 1" in cfg.score.note and "not normalised" in cfg.score.note
    assert cfg.score.record() == {"alpha": 0.7, "beta": 0.5, "sum": 1.2, "note": cfg.score.note}
    from jaxcath import cli

    # the note is printed once, before anything is run (here the sweep stops at its missing mesh)
    rc = cli.main(
        [
            "sweep",
            "score.alpha=0.7",
            "score.beta=0.5",
            f"aorta.mesh={tmp_path / 'none.stl'}",
            f"output.root={tmp_path / 'o'}",
        ]
    )
    out, err = capsys.readouterr()
    assert rc == 2 and out.count("score.alpha + score.beta = 1.2") == 1, (out, err)
