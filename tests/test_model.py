"""Model files: the paper's Table I values, the general format, and validation errors."""

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import rise_jax
from rise_jax import load_model
from rise_jax.robot.model import _rpy_matrix, parse_model

DATA = Path(__file__).parent / "data"

# --------------------------------------------------------------------------- valid files


def _elementary(axis: int, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def test_rpy_matrix_is_scipys_extrinsic_xyz():
    """The model file's RPY convention against an independent implementation (scipy)."""
    rng = np.random.default_rng(0)
    angles = [np.zeros(3), np.array([0.0, np.pi / 2, 0.0]), *rng.uniform(-np.pi, np.pi, (200, 3))]
    for rpy in angles:
        np.testing.assert_allclose(_rpy_matrix(rpy), Rotation.from_euler("xyz", rpy).as_matrix(), rtol=0, atol=1e-15)


def test_paper_model_matches_table1(paper):
    model, params = paper
    assert model.n_joints == 2 and model.n_dof == 8 and model.n_inputs == 6
    assert model.gravity == pytest.approx(9.81)
    np.testing.assert_array_equal(params.base_mass, 2.4)
    np.testing.assert_array_equal(params.link_mass, [0.41, 0.16])
    np.testing.assert_array_equal(params.base_inertia, np.diag([0.025, 0.025, 0.05]))
    np.testing.assert_array_equal(params.link_inertia[0], np.diag([0.005, 0.01, 0.01]))
    np.testing.assert_array_equal(params.link_inertia[1], np.diag([0.0, 2.3e-4, 2.3e-4]))
    assert float(params.total_mass) == pytest.approx(2.97)


def test_general_model_file(arm3):
    """arm3_mixed.toml: normalised oblique axis, RPY origins, full inertias as written."""
    model, params = arm3
    assert model.n_joints == 4 and model.n_dof == 10 and model.n_inputs == 8
    np.testing.assert_allclose(model.axis, [[0, 0, 1], [0, 1, 0], [1, 0, 0], [2**-0.5, 2**-0.5, 0]], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(model.axis, axis=1), 1.0, atol=1e-15)
    # origin_rotation = Rz(yaw) Ry(pitch) Rx(roll), as URDF, from the elementary rotations.
    for (roll, pitch, yaw), rotation in zip(model.origin_rpy, model.origin_rotation):
        expected = _elementary(2, yaw) @ _elementary(1, pitch) @ _elementary(0, roll)
        np.testing.assert_allclose(rotation, expected, atol=1e-15)
    np.testing.assert_array_equal(model.origin_rpy[3], [0.0, 0.0, 0.0])  # default
    np.testing.assert_array_equal(
        params.base_inertia, [[0.031, 0.002, -0.001], [0.002, 0.027, 0.0015], [-0.001, 0.0015, 0.052]]
    )
    np.testing.assert_array_equal(
        params.link_inertia[0], [[0.006, 0.001, -0.0005], [0.001, 0.008, 0.0007], [-0.0005, 0.0007, 0.005]]
    )
    np.testing.assert_array_equal(params.link_inertia[1], np.diag([0.0008, 0.004, 0.0045]))
    assert np.all(params.link_com != 0.0)
    assert model.name == "arm3_mixed"


def test_no_arm_model(no_arm):
    model, params = no_arm
    assert model.n_joints == 0 and model.n_dof == 6 and model.n_inputs == 4
    assert params.link_mass.shape == (0,) and params.link_inertia.shape == (0, 3, 3) and params.link_com.shape == (0, 3)
    assert float(params.total_mass) == pytest.approx(1.6)


def test_parse_model_dict_and_defaults():
    doc = {"base": {"mass": 1.0, "inertia": [[0.1, 0.01, 0.0], [0.01, 0.1, 0.0], [0.0, 0.0, 0.15]]},
           "joints": [{"axis": [0, 0, 2], "mass": 0.5, "inertia": [0.01, 0.01, 0.01]}]}  # fmt: skip
    model, params = parse_model(doc)
    assert model.gravity == pytest.approx(9.81) and model.name == "<model>"
    np.testing.assert_array_equal(model.axis[0], [0, 0, 1])
    np.testing.assert_array_equal(model.origin_xyz[0], [0, 0, 0])
    np.testing.assert_array_equal(model.origin_rotation[0], np.eye(3))
    np.testing.assert_array_equal(params.link_com[0], [0, 0, 0])
    np.testing.assert_array_equal(params.base_inertia[0, 1], 0.01)


def test_params_astype(paper):
    import jax.numpy as jnp

    _, params = paper
    p32 = params.astype(jnp.float32)
    assert all(x.dtype == jnp.float32 for x in p32)
    assert isinstance(p32, rise_jax.PhysicalParams)


# --------------------------------------------------------------------------- invalid files

GOOD = """\
gravity = 9.81

[base]
mass = 2.4
inertia = [0.025, 0.025, 0.05]

[[joints]]
origin_xyz = [0.0, 0.0, -0.08]
origin_rpy = [0.0, 1.5707963267948966, 0.0]
axis = [0.0, 1.0, 0.0]
mass = 0.41
com = [0.125, 0.0, 0.0]
inertia = [0.005, 0.01, 0.01]

[[joints]]
origin_xyz = [0.25, 0.0, 0.0]
axis = [0.0, 1.0, 0.0]
mass = 0.16
com = [0.065, 0.0, 0.0]
inertia = [[0.0001, 0.0, 0.0], [0.0, 0.00023, 0.0], [0.0, 0.0, 0.00023]]
"""

JOINT2 = GOOD.index("[[joints]]", GOOD.index("[[joints]]") + 1)


def edit(text, old, new, after=0):
    """Replace the first ``old`` at or after offset ``after`` (so joint 2 can be targeted)."""
    at = text.index(old, after)
    return text[:at] + new + text[at + len(old) :]


def joint2(old, new):
    return edit(GOOD, old, new, after=JOINT2)


def joint1(old, new):
    return edit(GOOD, old, new, after=GOOD.index("[[joints]]"))


# (id, file text, where, field, message fragment)
BAD = [
    ("missing-mass", joint2("mass = 0.16\n", ""), "joint 2", "mass", "missing"),
    ("missing-axis", joint1("axis = [0.0, 1.0, 0.0]\n", ""), "joint 1", "axis", "missing"),
    ("missing-inertia", joint2("inertia = [[", "#inertia = [["), "joint 2", "inertia", "missing"),
    ("missing-base", edit(GOOD, "[base]\nmass = 2.4\ninertia = [0.025, 0.025, 0.05]\n", ""),
     "top level", "base", "missing"),
    ("missing-base-mass", edit(GOOD, "mass = 2.4\n", ""), "base", "mass", "missing"),
    ("missing-base-inertia", edit(GOOD, "inertia = [0.025, 0.025, 0.05]\n", ""), "base", "inertia", "missing"),
    ("xyz-2-entries", joint2("origin_xyz = [0.25, 0.0, 0.0]", "origin_xyz = [0.25, 0.0]"),
     "joint 2", "origin_xyz", "3 numbers"),
    ("rpy-4-entries", joint1("origin_rpy = [0.0, 1.5707963267948966, 0.0]", "origin_rpy = [0, 0, 0, 0]"),
     "joint 1", "origin_rpy", "3 numbers"),
    ("inertia-4-entries", joint1("inertia = [0.005, 0.01, 0.01]", "inertia = [0.005, 0.01, 0.01, 0.0]"),
     "joint 1", "inertia", "3 numbers"),
    ("inertia-2-rows", joint2("inertia = [[0.0001, 0.0, 0.0], ", "inertia = ["), "joint 2", "inertia", "3x3"),
    ("inertia-short-row", joint2("[0.0, 0.00023, 0.0]", "[0.0, 0.00023]"), "joint 2", "inertia", "3x3"),
    ("negative-mass", joint1("mass = 0.41", "mass = -0.41"), "joint 1", "mass", "must be in [0, "),
    ("negative-base-mass", edit(GOOD, "mass = 2.4", "mass = -2.4"), "base", "mass", "must be in [0, "),
    ("non-symmetric", joint2("[0.0, 0.00023, 0.0], [0.0", "[0.00002, 0.00023, 0.0], [0.0"),
     "joint 2", "inertia", "symmetric"),
    ("not-psd", joint1("inertia = [0.005, 0.01, 0.01]", "inertia = [0.005, 0.01, -0.001]"),
     "joint 1", "inertia", "positive semi-definite"),
    ("not-psd-3x3",
     joint2("[[0.0001, 0.0, 0.0], [0.0, 0.00023, 0.0]", "[[0.0001, 0.0003, 0.0], [0.0003, 0.00023, 0.0]"),
     "joint 2", "inertia", "positive semi-definite"),
    ("triangle", joint1("inertia = [0.005, 0.01, 0.01]", "inertia = [1, 1, 3]"),
     "joint 1", "inertia", "triangle inequality"),
    ("triangle-base", edit(GOOD, "inertia = [0.025, 0.025, 0.05]", "inertia = [0.01, 0.02, 0.05]"),
     "base", "inertia", "triangle inequality"),
    ("zero-axis", joint2("axis = [0.0, 1.0, 0.0]", "axis = [0.0, 0.0, 0.0]"), "joint 2", "axis", "non-zero"),
    ("unknown-joint-key", joint1("com = ", "comm = "), "joint 1", "comm", "unknown key"),
    ("unknown-base-key", edit(GOOD, "mass = 2.4", "mas = 2.4"), "base", "mas", "unknown key"),
    ("unknown-top-key", edit(GOOD, "gravity = 9.81", "gravty = 9.81"), "top level", "gravty", "unknown key"),
    ("string-mass", joint2("mass = 0.16", 'mass = "0.16"'), "joint 2", "mass", "must be a number"),
    ("bool-mass", joint2("mass = 0.16", "mass = true"), "joint 2", "mass", "must be a number"),
    ("string-in-vector", joint1("com = [0.125, 0.0, 0.0]", 'com = [0.125, "x", 0.0]'),
     "joint 1", "com", "must be a number"),
    ("string-in-inertia", joint2("[0.0, 0.0, 0.00023]]", '[0.0, 0.0, "big"]]'),
     "joint 2", "inertia", "must be a number"),
    ("nan-mass", joint1("mass = 0.41", "mass = nan"), "joint 1", "mass", "finite"),
    ("inf-xyz", joint2("origin_xyz = [0.25, 0.0, 0.0]", "origin_xyz = [inf, 0.0, 0.0]"),
     "joint 2", "origin_xyz", "finite"),
    ("vector-not-list", joint1("axis = [0.0, 1.0, 0.0]", "axis = 1.0"), "joint 1", "axis", "3 numbers"),
    ("negative-gravity", edit(GOOD, "gravity = 9.81", "gravity = -9.81"), "top level", "gravity", "> 0"),
    ("zero-gravity", edit(GOOD, "gravity = 9.81", "gravity = 0"), "top level", "gravity", "> 0"),
    ("huge-base-mass", edit(GOOD, "mass = 2.4", "mass = 1e300"), "base", "mass", "1e+06"),
    ("string-gravity", edit(GOOD, "gravity = 9.81", 'gravity = "down"'), "top level", "gravity", "must be a number"),
    ("total-mass-zero",
     edit(joint1("mass = 0.41", "mass = 0.0").replace("mass = 0.16", "mass = 0"), "mass = 2.4", "mass = 0.0"),
     "top level", "mass", "total mass"),
    ("joints-not-array", "joints = 3\n" + GOOD[: GOOD.index("[[joints]]")],
     "top level", "joints", "array"),
]  # fmt: skip


@pytest.mark.parametrize("text, where, field, fragment", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_model_file(tmp_path, text, where, field, fragment):
    path = tmp_path / "bad_model.toml"
    path.write_text(text)
    pattern = f"^{re.escape(str(path))}: {re.escape(where)}: field '{re.escape(field)}': .*{re.escape(fragment)}"
    with pytest.raises(ValueError, match=pattern):
        load_model(path)


def test_good_template_loads(tmp_path):
    """The template the bad files are made from is itself valid (so each error is the edit's)."""
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    model, params = load_model(path)
    assert model.n_joints == 2 and model.name == "good"
    np.testing.assert_array_equal(params.link_inertia[1], np.diag([0.0001, 0.00023, 0.00023]))


def test_unreadable_file(tmp_path):
    missing = tmp_path / "nowhere" / "model.toml"
    with pytest.raises(ValueError, match=f"^{re.escape(str(missing))}: cannot read model file"):
        load_model(missing)
    with pytest.raises(ValueError, match=f"^{re.escape(str(tmp_path))}: cannot read model file"):
        load_model(tmp_path)  # a directory


def test_invalid_toml(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(GOOD.replace("mass = 0.41", "mass = = 0.41"))
    with pytest.raises(ValueError, match=f"^{re.escape(str(path))}: not valid TOML"):
        load_model(path)


def test_parse_model_names_source():
    with pytest.raises(ValueError, match=r"^my-source: joint 1: field 'mass': missing"):
        parse_model(
            {"base": {"mass": 1.0, "inertia": [1, 1, 1]}, "joints": [{"axis": [1, 0, 0], "inertia": [1, 1, 1]}]},
            source="my-source",
        )


@pytest.mark.parametrize(
    "joint",
    [
        "mass = 0.0\ninertia = [0.0, 0.0, 0.0]\ncom = [0.1, 0.0, 0.0]",  # massless tip link
        "mass = 0.5\ninertia = [0.0, 0.0, 0.0]\ncom = [0.0, 0.0, 0.0]",  # point mass on its own axis
    ],
)
def test_joint_that_moves_nothing_is_rejected(tmp_path, joint):
    path = tmp_path / "singular.toml"
    path.write_text(f"[base]\nmass = 1.0\ninertia = [0.1, 0.1, 0.1]\n[[joints]]\naxis = [0.0, 1.0, 0.0]\n{joint}\n")
    with pytest.raises(ValueError, match=r"joint 1: field 'inertia': this joint moves no mass"):
        rise_jax.load_model(path)
