"""Configuration enumeration: the paper's 110, names, lengths, padding."""

import numpy as np
import pytest

from jaxcath.catheter.design import enumerate_configurations, make_configuration, pack_designs
from jaxcath.config import ComponentsConfig, DesignConfig
from jaxcath.errors import JaxcathError


@pytest.fixture(scope="module")
def configs():
    return enumerate_configurations(ComponentsConfig(), DesignConfig())


def test_paper_count_and_families(configs):
    assert len(configs) == 110
    names = [c.name for c in configs]
    assert len(set(names)) == 110
    fam1 = [c for c in configs if c.family == 1]
    fam2 = [c for c in configs if c.family == 2]
    assert len(fam1) == 9 + 81 and len(fam2) == 2 + 18
    # family 2: the actuator between valve and sensors is at most 20 mm (intrusion < 75 mm)
    assert sorted(c.name for c in fam2 if len(c.actuator_lengths_mm) == 1) == ["vmif-10", "vmif-20"]
    assert {c.name for c in fam2 if c.name.startswith("mvmif-")} == {
        f"mvmif-{a}-{b}" for a in range(10, 100, 10) for b in (10, 20)
    }
    for name in ("mvmif-40-10", "mmvif-90-10", "vmif-20", "mvif-10", "mmvif-10-90"):
        assert name in names
    assert all(c.distal_length_mm < 75 for c in configs)


def test_names_follow_parts(configs):
    letter = {"actuator": "m", "valve": "v", "ivus": "i", "force": "f"}
    for c in configs:
        letters = "".join(letter[p.kind] for p in c.parts if p.kind != "spacer")
        assert c.name == letters + "-" + c.lengths_label
        assert c.parts[-1].kind == "force" and c.parts[-2].kind == "ivus"
        kinds = [p.kind for p in c.parts]
        for i, k in enumerate(kinds):  # every actuator enclosed by spacers
            if k == "actuator":
                assert kinds[i - 1] == "spacer" and kinds[i + 1] == "spacer"


def test_table_ii_ranges(configs):
    lengths = [c.length_mm for c in configs]
    assert min(lengths) == 80 and max(lengths) == 260  # Table II: 80-260 mm
    c = make_configuration(2, (40,), (10,), ComponentsConfig())
    assert c.name == "mvmif-40-10"
    assert c.length_mm == 20 + 15 + 25 + 2 * (5 + 5) + 40 + 10
    assert c.distal_length_mm == 20 + 15 + 5 + 10 + 5


def test_rule_is_configurable():
    comps = ComponentsConfig()
    one = enumerate_configurations(comps, DesignConfig(max_actuators=1))
    assert sorted(c.name for c in one if c.family == 2) == ["vmif-10", "vmif-20"]
    assert len(one) == 11
    wide = enumerate_configurations(comps, DesignConfig(max_actuators=1, intrusion_limit_mm=200))
    assert len(wide) == 18
    coarse = enumerate_configurations(comps, DesignConfig(length_step_mm=40))  # 10, 50, 90
    assert len([c for c in coarse if c.family == 1]) == 3 + 9
    only = enumerate_configurations(comps, DesignConfig(only="vmif-20, mvif-30"))
    assert [c.name for c in only] == ["vmif-20", "mvif-30"]
    with pytest.raises(JaxcathError, match="did you mean 'vmif-20'"):
        enumerate_configurations(comps, DesignConfig(only="vmif-02"))


def test_pack_designs(configs):
    d = DesignConfig()
    b = pack_designs(configs, d, n_parts=9, n_actuators=2)
    assert b.part_length.shape == (110, 9) and b.actuator_length.shape == (110, 2)
    np.testing.assert_allclose(b.part_length.sum(1), b.length)
    n_points = b.sample_mask.sum(1)
    assert 37 <= n_points.min() and n_points.max() <= 130  # Table II: 37-125
    for i, c in enumerate(configs):
        # samples are at most the point spacing apart and end at the tip
        parts, s = b.sample_part[i][b.sample_mask[i]], b.sample_s[i][b.sample_mask[i]]
        arc = np.cumsum(np.r_[0, b.part_length[i]])[parts] + s
        assert arc[0] == 0 and arc[-1] == pytest.approx(c.length_mm)
        assert np.all(np.diff(arc) <= d.point_spacing_mm + 1e-9) and np.all(np.diff(arc) > 0)
        k = len(c.actuator_lengths_mm)
        np.testing.assert_allclose(b.kappa_max[i, :k], 2 * np.pi / (np.array(c.actuator_lengths_mm) + 20))
        assert np.all(b.kappa_max[i, k:] == 0) and b.actuator_mask[i].sum() == k
