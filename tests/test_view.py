"""`rise-jax view`: trajectory rows -> MuJoCo qpos (checked against rise_jax.physics.kinematics
through MuJoCo's own forward kinematics), the run folder's model, one line without a
display; and the command registry behind it (top-level --help loads no command)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from cli_helpers import run_cli

from rise_jax.cli import view
from rise_jax.cli.main import SUMMARIES, main, registered
from rise_jax.physics.kinematics import link_frames, tool_position
from rise_jax.robot.model import load_model, paper_model

mujoco = pytest.importorskip("mujoco")

DATA = Path(__file__).parent / "data"
ENTRY = Path(sys.executable).with_name("rise-jax")
HINT = "(use rise-jax simulate --animate flight.gif instead)"


def _rows(model, count=5, seed=0):
    """Trajectory rows q = [p; phi; theta] with large angles (every axis, both signs)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, (count, model.n_dof))
    q[:, 3:6] *= np.array([1.4, 1.4, 3.1])  # roll, pitch within +-pi/2; yaw around the circle
    q[:, 6:] *= 3.0
    return q


def _mujoco_positions(model, nominal, q):
    """(joint origins (F, n, 3), tool points (F, 3)) from MuJoCo's mj_kinematics of view's MJCF."""
    mj = mujoco.MjModel.from_xml_string(view.viewer_mjcf(model, nominal))
    data = mujoco.MjData(mj)
    links = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"link{i + 1}") for i in range(model.n_joints)]
    tool = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, "tool")
    origins, tools = [], []
    for qpos in view.trajectory_qpos(q):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(mj, data)
        origins.append(data.xpos[links].copy())
        tools.append(data.site_xpos[tool].copy())
    return np.array(origins), np.array(tools)


@pytest.mark.parametrize("which", ["paper", "arm3_tool.toml", "arm3_fixed.urdf", "yaw_first_arm3.toml"])
def test_qpos_puts_every_link_and_the_tool_where_rise_jax_kinematics_does(which):
    """Joint origins and the tool point of a few rows, MuJoCo against rise_jax, to 1e-9 m."""
    model, nominal = paper_model() if which == "paper" else load_model(DATA / which)
    q = _rows(model)
    origins, tools = _mujoco_positions(model, nominal, q)
    for k, row in enumerate(q):
        frames = link_frames(model, nominal, jnp.asarray(row))
        np.testing.assert_allclose(origins[k], np.asarray(frames.joint_origin), rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            tools[k], np.asarray(tool_position(model, nominal, jnp.asarray(row))), rtol=0, atol=1e-9
        )


def test_rows_that_are_not_finite_repeat_the_last_finite_one():
    model, _ = paper_model()
    q = _rows(model, count=4)
    q[2] = np.nan
    qpos = view.trajectory_qpos(q)
    np.testing.assert_array_equal(qpos[2], qpos[1])
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=1), 1.0, rtol=1e-12)


def _run_folder(tmp_path, model_arg=None, cwd=None) -> Path:
    """A simulate-like folder: trajectory.npz of a few rows and run.json."""
    model, _ = paper_model()
    folder = tmp_path / "run"
    folder.mkdir()
    q = _rows(model, count=3)
    np.savez(folder / "trajectory.npz", t=np.array([0.0, 0.1, 0.2]), q=q, tool_desired=np.zeros((3, 3)))
    argv = ["simulate", "--out", str(folder)] + ([] if model_arg is None else ["--model", model_arg])
    record = {"command": "simulate", "argv": argv, "cwd": str(cwd or tmp_path), "finished": True}
    (folder / "run.json").write_text(json.dumps(record))
    return folder


def test_without_a_display_it_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, out, err = run_cli(main, ["view", str(_run_folder(tmp_path))], capsys)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rise-jax view: error: no display: ") and lines[0].endswith(HINT)


def test_without_mujoco_it_says_to_install_the_viewer_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now raises ImportError
    code, _, err = run_cli(main, ["view", str(_run_folder(tmp_path))], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "viewer extra" in err


def test_a_folder_without_a_trajectory_is_one_line(tmp_path, capsys):
    code, _, err = run_cli(main, ["view", str(tmp_path)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no trajectory.npz" in err


def test_the_model_is_the_one_the_run_recorded(tmp_path):
    assert view.recorded_model(_run_folder(tmp_path)) is None  # no --model: the paper's arm
    (tmp_path / "a").mkdir()
    folder = _run_folder(tmp_path / "a", model_arg="models/arm.toml", cwd="/somewhere")
    assert view.recorded_model(folder) == "/somewhere/models/arm.toml"
    (folder / "metrics.json").write_text(json.dumps({"model": "/abs/arm.urdf"}))  # a kept montecarlo draw
    assert view.recorded_model(folder) == "/abs/arm.urdf"


@pytest.mark.skipif(
    shutil.which("Xvfb") is None, reason="Xvfb is not installed: no virtual display to open the viewer on"
)
@pytest.mark.skipif(not ENTRY.exists(), reason="the rise-jax script is installed by pip install -e .")
def test_under_xvfb_the_viewer_opens_and_replays(tmp_path):
    display = ":97"
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "800x600x24"], stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        env = dict(os.environ, DISPLAY=display)
        proc = subprocess.Popen([str(ENTRY), "view", str(_run_folder(tmp_path))], env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
        try:
            deadline = time.monotonic() + 120
            line = ""
            while time.monotonic() < deadline and proc.poll() is None and not line:
                line = proc.stdout.readline()
            assert line.startswith("replaying "), (line, proc.poll())
        finally:
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
        assert "Traceback" not in err, err
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)


# --- the registry: `rise-jax --help` lists the commands without loading them ------------------


def test_the_help_lines_are_the_commands_own():
    found = registered()
    assert set(SUMMARIES) <= set(found), set(SUMMARIES) - set(found)
    for name, ep in found.items():
        if name in SUMMARIES:
            assert ep.load().help == SUMMARIES[name], name


def test_top_level_help_loads_no_command_and_no_numerical_library():
    code = (
        "import sys\n"
        "from rise_jax.cli.main import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = sorted(m for m in ('jax', 'numpy', 'scipy', 'matplotlib', 'mujoco', 'tuning', 'rise_jax.cli.common')"
        " if m in sys.modules)\n"
        "print('LOADED', heavy)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert "LOADED []" in proc.stdout, proc.stdout + proc.stderr
    assert "view" in proc.stdout and "simulate" in proc.stdout
