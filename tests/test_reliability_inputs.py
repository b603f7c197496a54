"""Bad inputs are reported on the field that holds them, in one line with no warning before
it: raw model geometry has bounds of its own, integers beyond a float's range are a
message (not an OverflowError), and oversized runs are refused before any work."""

import json
from pathlib import Path

import pytest
from cli_helpers import run_cli

from rise_jax.cli.main import main
from rise_jax.robot.model import load_model

ROOT = Path(__file__).parent.parent
PAPER = (ROOT / "rise_jax" / "data" / "paper_arm.toml").read_text()
PAPER_URDF = (Path(__file__).parent / "data" / "paper_arm.urdf").read_text()
TABLE1 = json.loads((ROOT / "rise_jax" / "data" / "gains" / "rise_table1.json").read_text())
HUGE = "9" * 400  # an integer no float can hold


def _joint2(old: str, new: str) -> str:
    head, tail = PAPER.rsplit("[[joints]]", 1)
    assert old in tail
    return head + "[[joints]]" + tail.replace(old, new)


MODELS = {
    # name: (file suffix, text, words the one error line must contain)
    "axis_1e308": (".toml", PAPER.replace("axis = [0.0, 1.0, 0.0]", "axis = [1e308, 1e308, 0.0]", 1),
                   ["joint 1", "field 'axis'", "direction"]),
    "origin_xyz_on_joint_2": (".toml", _joint2("origin_xyz = [0.25, 0.0, 0.0]", "origin_xyz = [1e200, 0.0, 0.0]"),
                              ["joint 2", "field 'origin_xyz'", "1000 m"]),
    "com_on_joint_2": (".toml", _joint2("com = [0.065, 0.0, 0.0]", "com = [1e200, 0.0, 0.0]"),
                       ["joint 2", "field 'com'", "1000 m"]),
    "origin_rpy_1e300": (".toml", PAPER.replace("origin_rpy = [0.0, 1.5707963267948966, 0.0]", "origin_rpy = [0.0, 1e300, 0.0]"),
                         ["joint 1", "field 'origin_rpy'", "4 pi"]),
    "origin_rpy_3_turns": (".toml", _joint2("origin_rpy = [0.0, 0.0, 0.0]", "origin_rpy = [0.0, 0.0, 19.0]"),
                           ["joint 2", "field 'origin_rpy'", "4 pi"]),
    "gravity_1e308": (".toml", PAPER.replace("gravity = 9.81", "gravity = 1e308"), ["top level", "field 'gravity'"]),
    "mass_400_digits": (".toml", PAPER.replace("mass = 2.4", f"mass = {HUGE}"),
                        ["base", "field 'mass'", "400 digits"]),
    "offset_400_digits": (".toml", PAPER.replace("origin_xyz = [0.0, 0.0, -0.08]", f"origin_xyz = [0.0, 0.0, -{HUGE}]"),
                          ["joint 1", "field 'origin_xyz'", "400 digits"]),
    "torque_400_digits": (".toml", PAPER.replace("gravity = 9.81", f"gravity = 9.81\n[limits]\ntorque_max = {HUGE}"),
                          ["limits", "field 'torque_max'", "400 digits"]),
    "integer_5000_digits": (".toml", PAPER.replace("mass = 2.4", "mass = " + "9" * 5000), ["out of range"]),
    "urdf_no_links": (".urdf", '<robot name="empty"></robot>', ["no <link> elements"]),
    "urdf_axis_1e308": (".urdf", PAPER_URDF.replace('<axis xyz="0 1 0"/>', '<axis xyz="1e308 1e308 0"/>', 1),
                        ["joint 'shoulder'", "<axis xyz>", "direction"]),
    "urdf_rpy_1e300": (".urdf", PAPER_URDF.replace('rpy="0 1.5707963267948966 0"', 'rpy="0 1e300 0"'),
                       ["joint 'shoulder'", "<origin rpy>", "4 pi"]),
    "urdf_joint_2_origin": (".urdf", PAPER_URDF.replace('<origin xyz="0.25 0 0"/>', '<origin xyz="1e200 0 0"/>'),
                            ["joint 'elbow'", "<origin xyz>", "1000 m"]),
    "urdf_link_2_com": (".urdf", PAPER_URDF.replace('<origin xyz="0.065 0 0"/>', '<origin xyz="1e200 0 0"/>'),
                        ["link 'forearm'", "<inertial> <origin xyz>", "1000 m"]),
}  # fmt: skip


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err  # no Theorem-2 warning before it either
    return lines[0]


@pytest.mark.parametrize("name", sorted(MODELS))
def test_bad_model_names_the_field_in_one_line(tmp_path, capsys, name):
    suffix, text, words = MODELS[name]
    path = tmp_path / f"{name}{suffix}"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_model(path)
    for word in words:
        assert word in str(info.value), str(info.value)
    out = tmp_path / "out"
    code, _, err = run_cli(main, ["simulate", "--model", str(path), "--duration", "0.02", "--out", str(out)], capsys)
    line = _one_line(err)
    assert code == 2 and all(word in line for word in words) and str(path) in line, line
    assert not out.exists()


def test_the_shipped_models_still_load():
    load_model(ROOT / "rise_jax" / "data" / "paper_arm.toml")
    load_model(Path(__file__).parent / "data" / "paper_arm.urdf")


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_gains_with_a_400_digit_integer_are_one_line(tmp_path, capsys):
    raw = dict(TABLE1)
    name = next(k for k, v in raw.items() if k != "controller" and isinstance(v, list))
    text = json.dumps(raw).replace(json.dumps(raw[name]), "[" + ", ".join([HUGE] * len(raw[name])) + "]", 1)
    path = _write(tmp_path, "g.json", text)
    code, _, err = run_cli(
        main, ["simulate", "--gains", path, "--duration", "0.02", "--out", str(tmp_path / "o")], capsys
    )
    line = _one_line(err)
    assert code == 2 and path in line and f"entry {name}" in line and "beyond a float's range" in line


def test_a_scenario_amplitude_of_400_digits_is_one_line(tmp_path, capsys):
    path = _write(tmp_path, "s.toml", f"[reference.x]\nterms = [ {{ amplitude = {HUGE}, omega = 1.0 }} ]\n")
    code, _, err = run_cli(
        main, ["simulate", "--scenario", path, "--duration", "0.02", "--out", str(tmp_path / "o")], capsys
    )
    line = _one_line(err)
    assert code == 2 and "field 'amplitude'" in line and "400 digits" in line


def test_a_non_finite_csv_value_names_file_channel_and_line(tmp_path, capsys):
    _write(tmp_path, "j2.csv", "t,value\n0,0\n1,nan\n2,0\n")
    path = _write(tmp_path, "s.toml", '[reference.joint2]\ncsv = "j2.csv"\n')
    code, _, err = run_cli(
        main, ["simulate", "--scenario", path, "--duration", "0.02", "--out", str(tmp_path / "o")], capsys
    )
    line = _one_line(err)
    assert code == 2 and "reference.joint2" in line and "j2.csv, line 3" in line and "'value'" in line


def test_an_error_after_the_gains_are_loaded_comes_without_the_theorem2_warning(tmp_path, capsys):
    """Table I's gains violate Theorem 2; simulate finds the --scale overflow after loading them."""
    argv = ["simulate", "--duration", "0.02", "--scale", "1e308", "--out", str(tmp_path / "o")]
    code, _, err = run_cli(main, argv, capsys)
    assert code == 2 and "--scale" in _one_line(err)


def test_montecarlo_beyond_a_day_is_refused_without_yes(tmp_path, capsys):
    out = tmp_path / "mc"
    code, _, err = run_cli(main, ["montecarlo", "--draws", "1000000000", "--out", str(out)], capsys)
    line = _one_line(err)
    assert code == 2 and "--draws 1000000000" in line and "days" in line and "--yes" in line
    assert not out.exists()


def test_check_gains_refuses_a_billion_draws(tmp_path, capsys):
    code, _, err = run_cli(main, ["check-gains", "--draws", "1000000000", "--out", str(tmp_path / "c")], capsys)
    assert code == 2 and "at most 100000" in _one_line(err)


def test_more_cpu_devices_than_cores_is_a_warning(monkeypatch, capsys):
    from rise_jax.batch.devices import ENV_OVERRIDE, device_count_warning, host_core_count

    cores = host_core_count()
    assert device_count_warning(cores) is None
    line = device_count_warning(1000)
    assert f"${ENV_OVERRIDE}=1000" in line and f"{cores} core" in line and "padded" in line
