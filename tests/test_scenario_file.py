"""Scenario files (rise_jax/scenarios/scenario_file.py): format, validation messages, shipped files."""

import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.scenarios.inverse_kinematics import hover_tool_position
from rise_jax.scenarios.references import (
    Sinusoids,
    disturbance_channel_names,
    paper_scenario,
    reference_channel_names,
    sinusoids,
)
from rise_jax.scenarios.scenario_file import (
    SHIPPED_SCENARIOS,
    load_scenario,
    parse_scenario,
    shipped_scenario,
)
from rise_jax.scenarios.splines import interpolating_spline

TIMES = [0.0, 0.37, 1.0, 2.5, 4.9, 7.3, 12.0]
DATA = Path(__file__).parent / "data"
THETA0 = [0.0, 0.6, 0.8]  # rad, a reachable pose of tests/data/arm3_tool.toml


def write(tmp_path, text, name="scenario.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def assert_same_signal(a: Sinusoids, b: Sinusoids, order=4):
    """Same values and derivatives at several times (independent of the padding to K terms)."""
    assert a.offset.shape == b.offset.shape
    for t in TIMES:
        for j, (da, db) in enumerate(zip(a.derivatives(t, order), b.derivatives(t, order))):
            np.testing.assert_allclose(np.asarray(da), np.asarray(db), rtol=0, atol=1e-12, err_msg=f"t={t}, order {j}")


# ---------------------------------------------------------------- good files


def test_empty_file_is_all_zero(tmp_path):
    scenario, duration = load_scenario(write(tmp_path, ""), n_joints=2)
    assert duration is None
    assert scenario.reference.offset.shape == (6,)
    assert scenario.disturbance.offset.shape == (8,)
    for t in TIMES:
        for s in scenario:
            for d in s.derivatives(t, 2):
                assert np.all(np.asarray(d) == 0.0)


def test_channels_land_in_documented_order(tmp_path):
    """Each named channel is the channel of reference_/disturbance_channel_names; others are zero."""
    n = 3
    ref_names, dist_names = reference_channel_names(n), disturbance_channel_names(n)
    lines = ["duration = 7"]
    for group, names in (("reference", ref_names), ("disturbance", dist_names)):
        for i, name in enumerate(names):
            if i % 2 == 0:
                lines += [f"[{group}.{name}]", f"offset = {i + 1}.5"]
    scenario, duration = load_scenario(write(tmp_path, "\n".join(lines)), n_joints=n)
    assert duration == 7.0 and isinstance(duration, float)
    for s, names in ((scenario.reference, ref_names), (scenario.disturbance, dist_names)):
        expected = [i + 1.5 if i % 2 == 0 else 0.0 for i in range(len(names))]
        np.testing.assert_array_equal(np.asarray(s(1.234)), expected)


def test_full_channel_round_trip(tmp_path):
    text = """
duration = 15.0
[reference.x]
offset = 0.25
terms = [
  { amplitude = 1.0, omega = 0.6283185307, phase = 1.5707963 },
  { amplitude = -0.2, omega = 3.0 },
]
[reference.joint2]
terms = [ { amplitude = 0.785, frequency_hz = 0.1, phase = 1.5708 } ]
[[disturbance.pitch.terms]]
amplitude = 0.5
omega = 2.0
phase = -1.0
[disturbance.z]
offset = 1.0
"""
    scenario, duration = load_scenario(write(tmp_path, text), n_joints=2)
    assert duration == 15.0
    ref = sinusoids(
        [
            [(1.0, 0.6283185307, 1.5707963), (-0.2, 3.0, 0.0)],
            [],
            [],
            [],
            [],
            [(0.785, 2 * math.pi * 0.1, 1.5708)],
        ],
        offsets=[0.25, 0, 0, 0, 0, 0],
    )
    dist = sinusoids(
        [[], [], [], [], [(0.5, 2.0, -1.0)], [], [], []],
        offsets=[0, 0, 1.0, 0, 0, 0, 0, 0],
    )
    assert_same_signal(scenario.reference, ref)
    assert_same_signal(scenario.disturbance, dist)
    # The raw arrays too: K = max number of terms, unused terms have amplitude 0.
    assert scenario.reference.amplitude.shape == (6, 2)
    np.testing.assert_array_equal(np.asarray(scenario.reference.amplitude), np.asarray(ref.amplitude))
    np.testing.assert_array_equal(np.asarray(scenario.reference.omega), np.asarray(ref.omega))
    np.testing.assert_array_equal(np.asarray(scenario.reference.phase), np.asarray(ref.phase))


def test_frequency_hz_is_two_pi_f(tmp_path):
    text_f = "[reference.yaw]\nterms = [ { amplitude = 0.3, frequency_hz = 0.05, phase = 0.2 } ]\n"
    text_w = f"[reference.yaw]\nterms = [ {{ amplitude = 0.3, omega = {2 * math.pi * 0.05!r}, phase = 0.2 }} ]\n"
    by_f, _ = load_scenario(write(tmp_path, text_f, "f.toml"), n_joints=1)
    by_w, _ = load_scenario(write(tmp_path, text_w, "w.toml"), n_joints=1)
    assert float(by_f.reference.omega[3, 0]) == 2 * math.pi * 0.05
    np.testing.assert_array_equal(np.asarray(by_f.reference.omega), np.asarray(by_w.reference.omega))
    assert_same_signal(by_f.reference, by_w.reference)


def test_derivatives_match_finite_differences(tmp_path):
    """Sinusoids.derivatives of a loaded channel = central differences of the order below."""
    text = """
[reference.x]
offset = 0.3
terms = [ { amplitude = 1.0, omega = 0.7, phase = 0.4 }, { amplitude = 0.25, frequency_hz = 0.6 } ]
[disturbance.joint1]
terms = [ { amplitude = 2.0, omega = 1.9, phase = -2.0 } ]
"""
    scenario, _ = load_scenario(write(tmp_path, text), n_joints=1)
    h = 1e-4
    for signal, channel in ((scenario.reference, 0), (scenario.disturbance, 6)):
        for t in TIMES:
            exact = [np.asarray(d)[channel] for d in signal.derivatives(t, order=3)]
            plus = [np.asarray(d)[channel] for d in signal.derivatives(t + h, order=3)]
            minus = [np.asarray(d)[channel] for d in signal.derivatives(t - h, order=3)]
            for j in range(1, 4):
                fd = (plus[j - 1] - minus[j - 1]) / (2 * h)
                np.testing.assert_allclose(exact[j], fd, rtol=1e-6, atol=1e-6, err_msg=f"t={t}, order {j}")
            # and the value itself by jax.grad, for good measure
            grad = jax.grad(lambda s: signal(s)[channel])(t)
            np.testing.assert_allclose(float(grad), exact[1], rtol=1e-12, atol=1e-12)


def test_dtype_is_passed_through(tmp_path):
    import jax.numpy as jnp

    path = write(tmp_path, "[reference.x]\nterms = [ { amplitude = 1.0, omega = 1.0 } ]\n")
    scenario, _ = load_scenario(path, n_joints=2, dtype=jnp.float32)
    for s in scenario:
        for leaf in s:
            assert leaf.dtype == jnp.float32


def test_parse_scenario_takes_a_dict():
    doc = {"duration": 3, "disturbance": {"joint1": {"offset": 0.5}}}
    scenario, duration = parse_scenario(doc, 1, source="inline")
    assert duration == 3.0
    np.testing.assert_array_equal(np.asarray(scenario.disturbance(0.0)), [0, 0, 0, 0, 0, 0, 0.5])


def test_zero_joints(tmp_path):
    scenario, _ = load_scenario(write(tmp_path, "[reference.yaw]\noffset = 0.1\n"), n_joints=0)
    assert scenario.reference.offset.shape == (4,)
    assert scenario.disturbance.offset.shape == (6,)


def test_scenario_is_a_pytree():
    """A loaded scenario goes through jit (and so vmap/grad) like any pytree."""
    scenario, _ = load_scenario(shipped_scenario("figure_eight"), n_joints=2)
    assert len(jax.tree_util.tree_leaves(scenario)) == 8
    jitted = jax.jit(lambda s, t: s.reference.derivatives(t, 2))
    for a, b in zip(jitted(scenario, 2.0), scenario.reference.derivatives(2.0, 2)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- shipped files


def test_paper_circle_is_paper_scenario_2():
    scenario, duration = load_scenario(shipped_scenario("paper_circle"), n_joints=2)
    assert duration == 15.0
    paper = paper_scenario(2, n_joints=2)
    assert_same_signal(scenario.reference, paper.reference)
    assert_same_signal(scenario.disturbance, paper.disturbance)
    # Same K (one term per channel) and the same numbers bit for bit.
    for mine, theirs in zip(scenario, paper):
        for a, b in zip(mine, theirs):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_figure_eight():
    scenario, duration = load_scenario(shipped_scenario("figure_eight.toml"), n_joints=2)
    assert duration == 15.0
    w = math.pi / 5
    for t in TIMES:
        ref = np.asarray(scenario.reference(t))
        np.testing.assert_allclose(
            ref,
            [
                math.sin(w * t),
                0.5 * math.sin(2 * w * t),
                0.1 * math.sin(w * t),
                0.3 * math.sin(2 * math.pi * 0.05 * t),
                math.pi / 4 * math.cos(w * t),
                math.pi / 4 * math.sin(w * t),
            ],
            atol=1e-12,
        )
    # the disturbance is the paper's
    assert_same_signal(scenario.disturbance, paper_scenario(2, n_joints=2).disturbance)


@pytest.mark.parametrize("name", SHIPPED_SCENARIOS)
def test_shipped_scenarios_load_for_other_arms(name):
    """A 2-joint file is a valid scenario for a 2- or more-joint arm (extra joints zero)."""
    scenario, _ = load_scenario(shipped_scenario(name), n_joints=4)
    assert scenario.reference.offset.shape == (8,)
    np.testing.assert_array_equal(np.asarray(scenario.reference(1.3))[6:], 0.0)
    with pytest.raises(ValueError, match=r"joint2.*the arm has 1 joint\b"):
        load_scenario(shipped_scenario(name), n_joints=1)


def test_unknown_shipped_scenario():
    with pytest.raises(ValueError, match="figure_eight"):
        shipped_scenario("square")


# ---------------------------------------------------------------- data options, end effector from CSV


@pytest.fixture(scope="module")
def tool_arm():
    """(model, nominal) of the inverse-kinematics tests' 3-joint arm with a tool."""
    return rise_jax.load_model(DATA / "arm3_tool.toml")


def test_interpolation_key_per_channel(tmp_path):
    """Each data channel gets its own option (default "smooth"), in one Spline."""
    (tmp_path / "y.csv").write_text("t,value\n0.0,0.0\n0.3,0.2\n2.0,0.25\n2.4,-0.1\n")
    text = """
[reference.x]
waypoints = { t = [0.0, 0.4, 3.0], value = [0.0, 0.5, 0.5] }
interpolation = "stop"

[reference.y]
csv = "y.csv"
interpolation = "monotone"

[reference.yaw]
waypoints = { t = [0.0, 1.0, 2.0], value = [0.0, 0.3, -0.1] }
"""
    scenario, _ = load_scenario(write(tmp_path, text), n_joints=1)
    x = ([0.0, 0.4, 3.0], [0.0, 0.5, 0.5])
    y = ([0.0, 0.3, 2.0, 2.4], [0.0, 0.2, 0.25, -0.1])
    yaw = ([0.0, 1.0, 2.0], [0.0, 0.3, -0.1])
    want = interpolating_spline([x, y, None, yaw, None], interpolation=["stop", "monotone", None, "smooth", None])
    for a, b in zip(scenario.reference.spline, want):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _circle_csv(path, model, nominal, times, radius=0.02):
    """A vertical circle (x-z) through the tool's hover position at THETA0; returns (3, T) m."""
    p0 = np.asarray(hover_tool_position(model, nominal, jnp.asarray(THETA0), jnp.zeros(3), 0.0))
    angle = 2.0 * np.pi * times / times[-1]
    points = p0[:, None] + radius * np.stack([1.0 - np.cos(angle), 0.0 * angle, np.sin(angle)])  # towards the CoM
    rows = "".join(f"{t:.17g},{x:.17g},{y:.17g},{z:.17g}\n" for t, (x, y, z) in zip(times, points.T))
    path.write_text("t,x,y,z\n" + rows)
    return points


@pytest.mark.parametrize("interpolation", ["smooth", "monotone"])
def test_end_effector_csv_round_trips_through_ik(tool_arm, tmp_path, interpolation):
    """[end_effector] csv: a densely sampled circle of 2 cm radius; the hover pose's tool at every
    CSV time is the CSV position to 1e-9 m (the IK tolerance)."""
    model, nominal = tool_arm
    times = np.linspace(0.0, 0.8, 41)
    points = _circle_csv(tmp_path / "tool.csv", model, nominal, times)
    text = f"""duration = 0.8

[end_effector]
csv = "tool.csv"
theta0 = {THETA0}
interpolation = "{interpolation}"
"""
    scenario, duration = load_scenario(write(tmp_path, text, "ee.toml"), 3, model=model, nominal=nominal)
    assert duration == 0.8
    ref = jax.vmap(scenario.reference)(jnp.asarray(times))
    tool = jax.vmap(lambda r: hover_tool_position(model, nominal, r[4:], r[:3], r[3]))(ref)
    error = np.abs(np.asarray(tool) - points.T).max()
    assert error <= 1e-9, error


EE_BAD = {
    "ee_both": (
        'waypoints = { t = [0, 1], x = [0, 0], y = [0, 0], z = [0, 0] }\ncsv = "tool.csv"\n',
        "t,x,y,z\n0,0,0,0\n1,0,0,0\n",
        r"end_effector: field 'csv': give either 'waypoints' or 'csv', not both",
    ),
    "ee_unknown_interpolation": (
        'csv = "tool.csv"\ninterpolation = "pchip"\n',
        "t,x,y,z\n0,0,0,0\n1,0,0,0\n",
        r"end_effector: field 'interpolation': must be one of 'smooth', 'stop', 'monotone', got 'pchip'",
    ),
    "ee_csv_missing_column": (
        'csv = "tool.csv"\n',
        "t,x,y\n0,0,0\n1,0,0\n",
        r"end_effector: field 'csv': .*tool\.csv, line 1: the first row must be the header 't,x,y,z', "
        r"got 't,x,y' \(missing column 'z'\)",
    ),
    "ee_csv_orientation_column": (
        'csv = "tool.csv"\n',
        "t,x,y,z,roll\n0,0,0,0,0\n1,0,0,0,0\n",
        r"field 'csv': .*tool\.csv, line 1: the first row must be the header 't,x,y,z', got 't,x,y,z,roll' "
        r"\(unknown column 'roll'; only these columns are read\)",
    ),
    "ee_csv_nan": (
        'csv = "tool.csv"\n',
        "t,x,y,z\n0,0,0,0\n1,0,nan,0\n",
        r"end_effector: field 'csv': .*tool\.csv, line 3: column 'y' must be finite, got 'nan'",
    ),
    "ee_csv_not_increasing": (
        'csv = "tool.csv"\n',
        "time,x,y,z\n0,0,0,0\n1,0,0,0\n1,0,0,0\n",
        r"field 'csv': .*tool\.csv, line 4: t = 1 is not after the previous row's t = 1",
    ),
    "ee_csv_short_row": (
        'csv = "tool.csv"\n',
        "t,x,y,z\n0,0,0,0\n1,0,0\n",
        r"field 'csv': .*tool\.csv, line 3: expected 4 columns \(t, x, y, z\), got 3",
    ),
    "ee_neither": ("theta0 = [0.0, 0.6, 0.8]\n", None, r"end_effector: field 'waypoints': missing or not a table"),
}
CHANNEL_BAD = {
    "unknown_interpolation": (
        '[reference.x]\nwaypoints = { t = [0, 1], value = [0, 1] }\ninterpolation = "linear"\n',
        r"reference\.x: field 'interpolation': must be one of 'smooth', 'stop', 'monotone', got 'linear'",
    ),
    "interpolation_not_string": (
        "[reference.x]\nwaypoints = { t = [0, 1], value = [0, 1] }\ninterpolation = 3\n",
        r"reference\.x: field 'interpolation': must be one of .*got 3",
    ),
    "interpolation_on_sinusoid": (
        '[reference.x]\noffset = 1.0\ninterpolation = "stop"\n',
        r"reference\.x: field 'interpolation': is for a data channel",
    ),
    "interpolation_on_disturbance": (
        '[disturbance.x]\noffset = 1.0\ninterpolation = "stop"\n',
        r"disturbance\.x: field 'interpolation': interpolation is for reference data channels",
    ),
}


@pytest.mark.parametrize("case", sorted(EE_BAD) + sorted(CHANNEL_BAD))
def test_bad_interpolation_or_end_effector_csv(tool_arm, tmp_path, case):
    model, nominal = tool_arm
    if case in EE_BAD:
        body, csv_text, pattern = EE_BAD[case]
        if csv_text is not None:
            (tmp_path / "tool.csv").write_text(csv_text)
        text = "[end_effector]\n" + body
    else:
        text, pattern = CHANNEL_BAD[case]
    path = write(tmp_path, text, f"{case}.toml")
    with pytest.raises(ValueError, match=pattern) as info:
        load_scenario(path, 3, model=model, nominal=nominal)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message


# ---------------------------------------------------------------- bad files

TERM = "{ amplitude = 1.0, omega = 1.0 }"

BAD = {
    "unknown_top_level": (
        "durations = 3\n",
        r"top level: field 'durations': unknown key; the top level has only 'duration', \[reference\], \[disturbance\]",
    ),
    "top_level_typo_hint": ("[references.x]\noffset = 1\n", r"'references'.*did you mean \[reference\]"),
    "duration_zero": ("duration = 0\n", r"field 'duration': must be > 0"),
    "duration_negative": ("duration = -2.5\n", r"field 'duration': must be > 0"),
    "duration_string": ('duration = "15 s"\n', r"field 'duration': must be a number, got '15 s'"),
    "duration_inf": ("duration = inf\n", r"field 'duration': must be finite"),
    "duration_bool": ("duration = true\n", r"field 'duration': must be a number"),
    "reference_not_table": ("reference = 3\n", r"top level: field 'reference': must be a table of channels"),
    "unknown_joint": (
        "[reference.joint3]\noffset = 1\n",
        r"reference: field 'joint3': unknown reference channel for a 2-joint arm; "
        r"the reference channels are x, y, z, yaw, joint1, joint2 \(the arm has 2 joints\)",
    ),
    "unknown_disturbance_channel": (
        "[disturbance.thrust]\noffset = 1\n",
        r"disturbance: field 'thrust': unknown disturbance channel.*x, y, z, roll, pitch, yaw, joint1, joint2",
    ),
    "roll_is_not_a_reference": (
        "[reference.roll]\noffset = 1\n",
        r"field 'roll': unknown reference channel.*'roll' is a disturbance channel only",
    ),
    "channel_not_table": ("[reference]\nx = 1.0\n", r"reference\.x: field 'x': must be a table with 'offset' and/or"),
    "unknown_channel_key": (
        "[reference.x]\namplitude = 1.0\n",
        r"reference\.x: field 'amplitude': unknown key; a channel table has only 'offset' and 'terms'",
    ),
    "offset_string": ('[disturbance.z]\noffset = "one"\n', r"disturbance\.z: field 'offset': must be a number"),
    "offset_nan": ("[disturbance.z]\noffset = nan\n", r"disturbance\.z: field 'offset': must be finite"),
    "terms_not_list": (
        "[reference.y]\nterms = 1.0\n",
        r"reference\.y: field 'terms': must be a list of tables",
    ),
    "term_not_table": (
        "[reference.y]\nterms = [1.0]\n",
        r"reference\.y, term 1: field 'terms': each term must be a table",
    ),
    "unknown_term_key": (
        f"[reference.yaw]\nterms = [ {TERM}, {{ amplitude = 1.0, omega = 1.0, freq = 2.0 }} ]\n",
        r"reference\.yaw, term 2: field 'freq': unknown key; a term has 'amplitude', exactly one of 'omega'",
    ),
    "missing_amplitude": (
        "[reference.x]\nterms = [ { omega = 1.0 } ]\n",
        r"reference\.x, term 1: field 'amplitude': missing",
    ),
    "amplitude_string": (
        "[reference.x]\nterms = [ { amplitude = '1', omega = 1.0 } ]\n",
        r"reference\.x, term 1: field 'amplitude': must be a number, got '1'",
    ),
    "amplitude_inf": (
        "[reference.x]\nterms = [ { amplitude = -inf, omega = 1.0 } ]\n",
        r"reference\.x, term 1: field 'amplitude': must be finite",
    ),
    "both_omega_and_frequency": (
        "[disturbance.joint2]\nterms = [ { amplitude = 1.0, omega = 1.0, frequency_hz = 0.2 } ]\n",
        r"disturbance\.joint2, term 1: field 'omega': give either 'omega' \(rad/s\) or 'frequency_hz' \(Hz\), not both",
    ),
    "neither_omega_nor_frequency": (
        "[disturbance.joint2]\nterms = [ { amplitude = 1.0, phase = 0.1 } ]\n",
        r"disturbance\.joint2, term 1: field 'omega': missing; give 'omega' \(rad/s\) or 'frequency_hz' \(Hz\)",
    ),
    "negative_frequency": (
        "[reference.z]\nterms = [ { amplitude = 1.0, frequency_hz = -0.5 } ]\n",
        r"reference\.z, term 1: field 'frequency_hz': must be >= 0, got -0.5",
    ),
    "negative_omega": (
        "[reference.z]\nterms = [ { amplitude = 1.0, omega = -3 } ]\n",
        r"reference\.z, term 1: field 'omega': must be >= 0, got -3",
    ),
    "omega_nan": (
        "[reference.z]\nterms = [ { amplitude = 1.0, omega = nan } ]\n",
        r"reference\.z, term 1: field 'omega': must be finite",
    ),
    "phase_string": (
        "[reference.z]\nterms = [ { amplitude = 1.0, omega = 1.0, phase = 'pi/2' } ]\n",
        r"reference\.z, term 1: field 'phase': must be a number, got 'pi/2'",
    ),
    "phase_list": (
        "[reference.z]\nterms = [ { amplitude = 1.0, omega = 1.0, phase = [0.1] } ]\n",
        r"reference\.z, term 1: field 'phase': must be a number",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_raises_one_value_error(tmp_path, case):
    text, pattern = BAD[case]
    path = write(tmp_path, text, f"{case}.toml")
    with pytest.raises(ValueError, match=pattern) as info:
        load_scenario(path, n_joints=2)
    assert str(info.value).startswith(f"{path}: "), "the message must name the file"


def test_invalid_toml(tmp_path):
    path = write(tmp_path, "[reference.x\noffset = 1\n", "broken.toml")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: not valid TOML"):
        load_scenario(path, n_joints=2)


def test_duplicate_channel_is_invalid_toml(tmp_path):
    path = write(tmp_path, "[reference.x]\noffset = 1\n[reference.x]\noffset = 2\n", "dup.toml")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(path, n_joints=2)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: cannot read scenario file \(No such file"):
        load_scenario(path, n_joints=2)


def test_directory_is_unreadable(tmp_path):
    with pytest.raises(ValueError, match="cannot read scenario file"):
        load_scenario(tmp_path, n_joints=2)


def test_binary_file(tmp_path):
    path = tmp_path / "blob.toml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: not a text file"):
        load_scenario(path, n_joints=2)


def test_bad_n_joints():
    with pytest.raises(ValueError, match="n_joints"):
        parse_scenario({}, -1)
