"""Rotor sets: the presets' geometry and matrices, validation, and the [rotors] table parser."""

import numpy as np
import pytest

from rise_jax.robot.rotors import (
    ARM_LENGTH,
    ROTOR_PRESETS,
    TIME_CONSTANT_DOWN,
    TIME_CONSTANT_UP,
    YAW_COEFFICIENT,
    make_rotors,
    parse_rotors,
    rotor_preset,
)

D = ARM_LENGTH / np.sqrt(2.0)  # quad X: each rotor's x and y offset, m
K = YAW_COEFFICIENT


def fail(field, message):
    """What a model file's parser passes in (rise_jax.robot.model's fail, for the [rotors] table)."""
    raise ValueError(f"vehicle.toml: rotors: field '{field}': {message}")


def test_quad_x_matrices_by_hand():
    # Rotors at 45, 135, 225, 315 degrees: front left, rear left, rear right, front right
    # (x forward, y left, z up), spins cw, ccw, cw, ccw. Roll torque y f, pitch torque -x f,
    # yaw torque yaw_sign k_m f for a +z axis.
    rotors = rotor_preset("quad_x")
    control = np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [D, D, -D, -D],
            [-D, D, D, -D],
            [K, -K, K, -K],
        ]
    )
    np.testing.assert_allclose(rotors.control_matrix(), control, rtol=0, atol=1e-15)
    wrench = np.concatenate([np.zeros((2, 4)), control], axis=0)
    np.testing.assert_allclose(rotors.wrench_matrix(), wrench, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rotors.allocation_matrix, np.linalg.inv(control), rtol=1e-12)


@pytest.mark.parametrize("name", ROTOR_PRESETS)
def test_presets(name):
    rotors = rotor_preset(name)
    r = {"quad_x": 4, "hex_x": 6, "octo_x": 8}[name]
    assert rotors.count == r and rotors.name == name
    angle = np.deg2rad(180.0 / r + 360.0 * np.arange(r) / r)
    np.testing.assert_allclose(rotors.position[:, 0], ARM_LENGTH * np.cos(angle), atol=1e-15)
    np.testing.assert_allclose(rotors.position[:, 1], ARM_LENGTH * np.sin(angle), atol=1e-15)
    np.testing.assert_array_equal(rotors.position[:, 2], 0.0)
    assert np.min(np.abs(rotors.position[:, 1])) > 0.05  # no rotor on the x axis
    np.testing.assert_array_equal(rotors.axis, np.tile([0.0, 0.0, 1.0], (r, 1)))
    np.testing.assert_allclose(np.sum(rotors.thrust_max), 58.3, rtol=1e-14)  # 2 x hover of 2.97 kg
    np.testing.assert_array_equal(rotors.thrust_min, 0.0)
    np.testing.assert_array_equal(rotors.time_constant_up, TIME_CONSTANT_UP)
    np.testing.assert_array_equal(rotors.time_constant_down, TIME_CONSTANT_DOWN)
    # Equal thrusts: no net torque (alternating spins cancel the drag torques).
    np.testing.assert_allclose(rotors.control_matrix() @ np.ones(r), [r, 0, 0, 0], atol=1e-14)
    per_rotor = {"quad_x": 14.575, "hex_x": 9.7167, "octo_x": 7.2875}[name]  # N, 58.3 / r
    np.testing.assert_allclose(rotors.thrust_max, per_rotor, rtol=1e-4)


def test_frozen_and_time_constants():
    rotors = rotor_preset("hex_x")
    with pytest.raises(AttributeError):
        rotors.name = "other"
    with pytest.raises(ValueError):
        rotors.thrust_max[0] = 1.0  # read-only: jitted code folded the old values in
    slow = rotors.with_time_constants(0.02, 0.04)
    np.testing.assert_array_equal(slow.time_constant_up, 0.02)
    np.testing.assert_array_equal(slow.time_constant_down, 0.04)
    np.testing.assert_array_equal(slow.position, rotors.position)
    assert rotors.time_constant_up[0] == TIME_CONSTANT_UP
    with pytest.raises(ValueError, match="rotor 1 time_constant_down"):
        rotors.with_time_constants(0.02, -1.0)


def test_tilted_rotor_wrench():
    """A tilted axis is normalised; its force has a lateral part and its torque is p x a."""
    quad = rotor_preset("quad_x")
    axis = np.array(quad.axis)
    axis[0] = [0.0, 1.0, 10.0]
    rotors = make_rotors(quad.position, axis, quad.yaw_sign, K, 0.0, 14.0)
    a = np.array([0.0, 1.0, 10.0]) / np.sqrt(101.0)
    np.testing.assert_allclose(rotors.axis[0], a)
    column = rotors.wrench_matrix()[:, 0]
    np.testing.assert_allclose(column[:3], a)
    np.testing.assert_allclose(column[3:], np.cross(quad.position[0], a) + K * a)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"thrust_min": [0, 0, 5.0, 0], "thrust_max": 5.0}, r"rotor 3 thrust_max.*thrust_min < thrust_max"),
        ({"thrust_min": -1.0}, r"rotor 1 thrust_max.*0 <= thrust_min"),
        ({"yaw_sign": [1, -1, 1, 0.5]}, r"rotor 4 yaw_sign"),
        ({"yaw_coefficient": [K, -K, K, K]}, r"rotor 2 yaw_coefficient"),
        ({"time_constant_up": [0, 0, 0, -0.01]}, r"rotor 4 time_constant_up"),
        ({"axis": [[0, 0, 1], [0, 0, 0], [0, 0, 1], [0, 0, 1]]}, r"rotor 2 axis.*non-zero"),
        ({"thrust_max": [14, 14, np.inf, 14]}, r"rotor 3 thrust_max.*finite"),
        ({"thrust_max": [14, 14, 14]}, r"thrust_max.*shape"),
    ],
)
def test_make_rotors_errors(change, match):
    quad = rotor_preset("quad_x")
    fields = dict(position=quad.position, axis=quad.axis, yaw_sign=quad.yaw_sign, yaw_coefficient=K,
                  thrust_min=0.0, thrust_max=14.0)  # fmt: skip
    fields.update(change)
    with pytest.raises(ValueError, match=match):
        make_rotors(**fields)


@pytest.mark.parametrize(
    "change",
    [
        {"position": np.zeros((4, 3))},  # all rotors at the CoM: no roll or pitch torque
        {"yaw_sign": np.ones(4)},  # one spin for all: the yaw torque is tied to the thrust
        {"position": np.zeros((3, 3)), "yaw_sign": [1, -1, 1]},  # three rotors
    ],
)
def test_rank_deficient_layouts(change):
    quad = rotor_preset("quad_x")
    fields = dict(position=quad.position, axis=(0, 0, 1), yaw_sign=quad.yaw_sign, yaw_coefficient=K,
                  thrust_min=0.0, thrust_max=14.0)  # fmt: skip
    fields.update(change)
    with pytest.raises(ValueError, match=r"field 'rotor'.*cannot produce every command.*rank [0-3] < 4"):
        make_rotors(**fields)


# --- the [rotors] table ------------------------------------------------------------------


def _hex_rotor_tables():
    hexa = rotor_preset("hex_x")
    return [
        {
            "position": [float(v) for v in hexa.position[i]],
            "spin": "cw" if hexa.yaw_sign[i] > 0 else "ccw",
            "yaw_coefficient": K,
            "thrust_max": float(hexa.thrust_max[i]),
            "time_constant_up": TIME_CONSTANT_UP,
            "time_constant_down": TIME_CONSTANT_DOWN,
        }
        for i in range(hexa.count)
    ]


def test_parse_preset_with_overrides():
    rotors = parse_rotors({"preset": "hex_x", "time_constant_up": 0.02, "time_constant_down": 0.04,
                           "thrust_max": 10, "yaw_coefficient": 0.02}, fail)  # fmt: skip
    hexa = rotor_preset("hex_x")
    assert rotors.count == 6 and rotors.name == "hex_x"
    np.testing.assert_array_equal(rotors.position, hexa.position)
    np.testing.assert_array_equal(rotors.time_constant_up, 0.02)
    np.testing.assert_array_equal(rotors.time_constant_down, 0.04)
    np.testing.assert_array_equal(rotors.thrust_max, 10.0)
    np.testing.assert_array_equal(rotors.yaw_coefficient, 0.02)
    plain = parse_rotors({"preset": "octo_x"}, fail)
    np.testing.assert_array_equal(plain.control_matrix(), rotor_preset("octo_x").control_matrix())


def test_parse_explicit_rotors():
    rotors = parse_rotors({"rotor": _hex_rotor_tables()}, fail)
    hexa = rotor_preset("hex_x")
    for key in ("position", "axis", "yaw_sign", "yaw_coefficient", "thrust_min", "thrust_max",
                "time_constant_up", "time_constant_down"):  # fmt: skip
        np.testing.assert_array_equal(getattr(rotors, key), getattr(hexa, key), err_msg=key)
    # Defaults: axis +z, thrust_min 0, no lag; a top-level value applies to every rotor.
    tables = [{k: v for k, v in t.items() if not k.startswith("time_")} for t in _hex_rotor_tables()]
    for t in tables:
        del t["thrust_max"]
    rotors = parse_rotors({"rotor": tables, "thrust_max": 9.0}, fail)
    np.testing.assert_array_equal(rotors.time_constant_up, 0.0)
    np.testing.assert_array_equal(rotors.thrust_max, 9.0)


def _with_rotor(index, **change):
    tables = _hex_rotor_tables()
    tables[index].update(change)
    return {"rotor": tables}


@pytest.mark.parametrize(
    "table, match",
    [
        ({"preset": "hex_x", "colour": "red"}, r"field 'colour': unknown key"),
        (_with_rotor(1, colour="red"), r"field 'rotor 2 colour': unknown key"),
        (_with_rotor(2, spin="clockwise"), r"field 'rotor 3 spin': must be \"ccw\" or \"cw\""),
        (_with_rotor(0, thrust_min=9.8), r"field 'rotor 1 thrust_max': need 0 <= thrust_min < thrust_max"),
        ({"preset": "quad_x", "thrust_min": 20.0}, r"field 'rotor 1 thrust_max': need 0 <= thrust_min"),
        ({"preset": "hex_x", "rotor": _hex_rotor_tables()}, r"field 'preset': give exactly one.*not both"),
        ({"thrust_max": 5.0}, r"field 'rotor': give exactly one of preset"),
        ({"preset": "tri_y"}, r"field 'preset': unknown preset 'tri_y'"),
        ({"preset": ["hex_x"]}, r"field 'preset': unknown preset \['hex_x'\]"),
        (_with_rotor(0, spin=["cw"]), r"field 'rotor 1 spin': must be"),
        ({"rotor": _hex_rotor_tables()[:3]}, r"field 'rotor': the 3 rotors cannot produce every command"),
        ({"preset": "hex_x", "thrust_max": "9"}, r"field 'thrust_max': must be a number"),
        (_with_rotor(3, position=[0.1, 0.2]), r"field 'rotor 4 position': must be a list of 3"),
        (_with_rotor(4, yaw_coefficient=None), r"field 'rotor 5 yaw_coefficient': must be a number"),
        ({"rotor": [{"position": [0, 0, 0], "spin": "cw", "thrust_max": 5}]},
         r"field 'rotor 1 yaw_coefficient': missing"),
        ({**_with_rotor(0), "yaw_coefficient": 0.01}, r"field 'rotor 1 yaw_coefficient': also given"),
        ({"rotor": "four"}, r"field 'rotor': must be a non-empty array of tables"),
    ],
)
def test_parse_errors(table, match):
    with pytest.raises(ValueError, match=r"^vehicle\.toml: rotors: " + match):
        parse_rotors(table, fail)


def test_parse_rank_deficient():
    tables = _hex_rotor_tables()
    for t in tables:
        t["position"] = [0.1, 0.0, 0.0]  # all rotors at one point
    with pytest.raises(ValueError, match=r"^vehicle\.toml: rotors: field 'rotor': the 6 rotors cannot produce"):
        parse_rotors({"rotor": tables}, fail)
