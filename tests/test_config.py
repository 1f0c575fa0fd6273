"""Config files, dotted overrides and their errors."""

from pathlib import Path

import pytest

from jaxcath.config import SweepConfig, load_config, to_toml
from jaxcath.errors import JaxcathError

ROOT = Path(__file__).resolve().parents[1]


def test_default_file_equals_defaults():
    assert load_config(ROOT / "configs" / "default.toml") == SweepConfig()


def test_overrides_and_round_trip(tmp_path):
    cfg = load_config(None, ["design.max_actuators=1", "score.alpha=0.5", "output.figures=false",
                             "design.only=vmif-20", "components.valve.length_mm=30"])
    assert cfg.design.max_actuators == 1 and cfg.score.alpha == 0.5 and cfg.output.figures is False
    assert cfg.components.valve.length_mm == 30.0 and cfg.design.only == "vmif-20"
    p = tmp_path / "c.toml"
    p.write_text(to_toml(cfg))
    assert load_config(p) == cfg


@pytest.mark.parametrize("override,match", [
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
])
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
