"""``jaxcath rod`` with a ``[wall]``: the rod pushed into a closed vessel surface (a mesh file)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from helpers import run_cli

CASE = """
[rod]
length_mm = 60.0
EI_Nmm2 = 500.0
nodes = 31
radius_mm = 0.5
rest_curvature_per_mm = [0.05, 0.0]

[base]
position_mm = [0.0, 0.0, -45.0]
tangent = [0.0, 0.0, 1.0]
normal = [1.0, 0.0, 0.0]

[wall]
mesh = "tube.stl"
spacing_mm = 0.5
insertion_steps = 6
"""


def tube(tmp_path, radius=4.0):
    """A closed cylinder along z (100 mm, its flat ends are the vessel's ends), written as STL."""
    m = trimesh.creation.cylinder(radius=radius, height=100.0, sections=96)
    m.export(tmp_path / "tube.stl")


@pytest.mark.slow
def test_a_precurved_rod_pushed_into_a_tube_presses_on_its_wall(tmp_path):
    """At rest the 60 mm rod would curl through 3 rad on a 20 mm radius, far outside a 4 mm
    tube: the wall holds it, every node stays inside, and the force acts where it touches."""
    tube(tmp_path)
    case = tmp_path / "case.toml"
    case.write_text(CASE)
    out = tmp_path / "out.csv"
    rc, stdout, stderr = run_cli(["rod", str(case), "-o", str(out)])
    assert rc == 0, stderr + stdout
    t = np.loadtxt(out, delimiter=",", skiprows=1)
    r = np.hypot(t[:, 1], t[:, 2])
    assert np.all(r[1:] <= 4.0 - 0.5 + 2e-3)  # the rod's surface inside the lumen
    force = t[:, 4]
    assert force.sum() > 0 and force[0] == 0.0
    touching = force > 0
    assert np.all(r[touching] > 3.4)  # the force acts where the rod touches the wall
    assert "wall force" in stdout and "touching" in stdout


@pytest.mark.parametrize(
    "edit, fragment",
    [
        (("position_mm = [0.0, 0.0, -45.0]", "position_mm = [9.0, 0.0, -45.0]"), "put the clamp inside"),
        (("spacing_mm = 0.5", "spacing_mm = 0.001"), "use wall.spacing_mm >="),
        (('mesh = "tube.stl"', 'mesh = "broken.stl"'), "broken.stl"),
    ],
)
def test_bad_wall_input_is_one_line_and_no_file(tmp_path, edit, fragment):
    tube(tmp_path)
    (tmp_path / "broken.stl").write_text("solid nothing\nendsolid nothing\n")
    case = tmp_path / "case.toml"
    case.write_text(CASE.replace(*edit))
    out = tmp_path / "out.csv"
    rc, _, stderr = run_cli(["rod", str(case), "-o", str(out)])
    assert rc == 2 and fragment in stderr, stderr
    assert len(stderr.strip().splitlines()) == 1 and not out.exists()
