"""Robot files: the rod schema, and every malformed file refused with one line."""

import subprocess
import sys

import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax.robot_files import RobotFileError, load_robot

GOOD = """type = "rod"
[rod]
length = 0.5
outer_diameter = 2.0e-3
inner_diameter = 0.5e-3
youngs_modulus = 200e9
poisson_ratio = 0.25
model = "cosserat"
weight_per_length = [0.0, -0.1, 0.0]
"""


def write(tmp_path, text, name="robot.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_good_file_builds_the_rod_it_describes(tmp_path):
    rod = load_robot(write(tmp_path, GOOD))
    ref = cj.Rod.from_material(0.5, 2e-3, 200e9, inner_diameter=0.5e-3, poisson_ratio=0.25,
                               model="cosserat", weight_per_length=[0, -0.1, 0])
    assert rod.shear_extension
    I = np.pi * (2e-3**4 - 0.5e-3**4) / 64
    assert np.isclose(rod.bending_torsion_stiffness[0], 200e9 * I)
    assert np.isclose(rod.bending_torsion_stiffness[2], 2 * 200e9 / 2.5 * I)
    assert np.allclose(rod.shear_extension_stiffness, ref.shear_extension_stiffness)


def test_shipped_rod_files_load_and_solve():
    for name in ["robots/cantilever.toml", "robots/precurved_rod.toml"]:
        model = load_robot(name)
        sol = cj.solve(model)
        assert bool(sol.converged), name


def test_sections_and_base_pose(tmp_path):
    model = load_robot("robots/precurved_rod.toml")
    assert np.allclose(model.section_lengths, [0.15, 0.15])
    assert np.allclose(model.section_curvatures[1], [5.0, 0.0, 0.0])
    R = np.asarray(model.base_rotation)
    assert np.isclose(R[0, 2], np.sin(0.1)), "euler_xyz = [0, 0.1, 0] tilts about y"


BAD = [
    ("unknown key", GOOD + "colour = 'red'\n", "colour: unknown key"),
    ("missing key", GOOD.replace("length = 0.5\n", ""), "length: missing required key"),
    ("wrong type", GOOD.replace("length = 0.5", 'length = "long"'), "length = 'long'"),
    ("negative length", GOOD.replace("length = 0.5", "length = -0.5"), "must be positive"),
    ("ID >= OD", GOOD.replace("inner_diameter = 0.5e-3", "inner_diameter = 3e-3"),
     "inner_diameter = 0.003: must be smaller than outer_diameter"),
    ("NaN", GOOD.replace("youngs_modulus = 200e9", "youngs_modulus = nan"),
     "youngs_modulus = nan: must be finite"),
    ("both G and nu",
     GOOD.replace("poisson_ratio = 0.25", "poisson_ratio = 0.25\nshear_modulus = 8e10"),
     "exactly one of shear_modulus and poisson_ratio"),
    ("bad model", GOOD.replace('"cosserat"', '"euler"'), "model = 'euler'"),
    ("vector length", GOOD.replace("[0.0, -0.1, 0.0]", "[0.0, -0.1]"), "must have 3 entries"),
    ("no type", GOOD.replace('type = "rod"', ""), "type: missing required key"),
    ("unknown type", GOOD.replace('"rod"', '"snake"'), "type = 'snake': unknown robot type"),
    ("unknown table", GOOD + "[extra]\nx = 1\n", "extra: unknown key"),
    ("not TOML", "type = rod = 3", "not valid TOML"),
    ("sections too long", GOOD + "[[rod.sections]]\nlength = 0.6\ncurvature = 1.0\n",
     "more than length"),
    ("bad rotation", GOOD + "[base]\nrotation = [[1,0,0],[0,1,0],[0,0,2]]\n",
     "not a rotation matrix"),
]


@pytest.mark.parametrize("label,text,message", BAD, ids=[b[0] for b in BAD])
def test_malformed_files_are_refused_with_one_line_naming_the_key(tmp_path, label, text,
                                                                   message):
    path = write(tmp_path, text)
    with pytest.raises(RobotFileError) as info:
        load_robot(path)
    text = str(info.value)
    assert message in text, f"{label}: {text}"
    assert "\n" not in text, "one line"
    assert str(path) in text, "names the file"


def test_missing_file_is_a_robot_file_error(tmp_path):
    with pytest.raises(RobotFileError, match="no such file"):
        load_robot(tmp_path / "nope.toml")


def test_models_import_nothing_from_the_robot_files_package():
    """The models hold equations only: the file format lives in ctr_jax.robot_files."""
    code = ("import sys\n"
            "import ctr_jax.models.rod, ctr_jax.models.concentric, ctr_jax.models.tendon\n"
            "import ctr_jax.models.planar, ctr_jax.dynamics\n"
            "loaded = [m for m in sys.modules if m.startswith('ctr_jax.robot_files')"
            " or m == 'ctr_jax.io']\n"
            "assert not loaded, loaded\n")
    subprocess.run([sys.executable, "-c", code], check=True)
