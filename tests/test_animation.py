"""Animations of a flight: the frame rule, the GIF's frames and size, the tool marker moving
on screen as the logged tool moves, stills, MP4 without ffmpeg, and ``simulate --animate``."""

import shutil

import numpy as np
import pytest
from cli_helpers import run_cli
from PIL import Image

import rise_jax
from rise_jax.cli.main import main
from rise_jax.reports.animation import TOOL_COLOUR, animate, check_video_path, frame_indices, save_frame

TOOL_RGB = np.array([int(TOOL_COLOUR[i : i + 2], 16) for i in (1, 3, 5)])


@pytest.fixture(scope="module")
def flight():
    """0.6 s of scenario 2 (the paper's circle) on the paper's arm."""
    return rise_jax.simulate(scenario="2", duration=0.6)


def _tool_centroid(image: Image.Image) -> np.ndarray:
    """(column, row) pixel centroid of the tool marker's colour in one frame."""
    rgb = np.asarray(image.convert("RGB"), np.int64)
    mask = np.all(np.abs(rgb - TOOL_RGB) < 40, axis=-1)
    assert mask.sum() >= 10, "the tool marker is not in the frame"
    rows, columns = np.nonzero(mask)
    return np.array([columns.mean(), rows.mean()])


def test_frame_rule():
    """Frame k shows start + k speed / fps, drawn from the last row at or before it."""
    t = np.arange(600) * 1e-3  # a 0.6 s log at 1 kHz
    assert frame_indices(t, fps=10, end=0.5).tolist() == [0, 100, 200, 300, 400, 500]
    assert frame_indices(t, fps=10, speed=2.0).tolist() == [0, 200, 400]
    assert frame_indices(t, fps=20, start=0.1, end=0.2).tolist() == [100, 150, 200]
    assert frame_indices(t, fps=1000).size == 600  # the end is cut at the last row, 0.599 s
    with pytest.raises(ValueError, match="positive"):
        frame_indices(t, fps=0)


def test_gif_frames_size_and_moving_tool(flight, tmp_path):
    """0.5 s at 10 fps: 6 frames of 480 x 400 pixels, and the tool marker moves with the tool."""
    path = flight.animate(tmp_path / "flight.gif", fps=10, end=0.5)
    rows = frame_indices(flight.trajectory.t, fps=10, end=0.5)
    tool = np.asarray(flight.trajectory.tool)
    moved = np.linalg.norm(tool[rows[-1]] - tool[rows[0]])
    assert moved > 0.01  # m: the logged tool moved between the first and the last frame
    with Image.open(path) as gif:
        assert gif.n_frames == 6
        assert gif.size == (480, 400)
        gif.seek(0)
        first = _tool_centroid(gif)
        gif.seek(gif.n_frames - 1)
        last = _tool_centroid(gif)
    assert np.linalg.norm(last - first) >= 1.0  # pixels


def test_still_png_and_trajectory_file(flight, paper, tmp_path):
    """save_frame draws from a trajectory.npz's arrays as from the result: the same PNG."""
    model, params = paper
    from_result = save_frame(flight, model, params, 0.3, tmp_path / "result.png", title="rise")
    arrays = {k: np.asarray(v) for k, v in flight.trajectory._asdict().items()}
    np.savez(tmp_path / "trajectory.npz", **arrays)
    with np.load(tmp_path / "trajectory.npz") as npz:
        from_file = save_frame(npz, model, params, 0.3, tmp_path / "file.png", title="rise")
    with Image.open(from_result) as a, Image.open(from_file) as b:
        assert a.size == (480, 400)
        assert np.array_equal(np.asarray(a), np.asarray(b))
        _tool_centroid(a)


def test_rotors_and_failure_caption(paper, tmp_path):
    """A hexarotor profile's rotors are drawn with thrust bars; the caption gives the status
    from the failure time on."""
    from rise_jax.reports.animation import _scene

    model, params = paper
    # 0.3 s: the program tests/test_realism_cli.py's `simulate --realism lab --duration 0.3` compiles
    result = rise_jax.simulate(duration=0.3, realism="lab")
    assert result.trajectory.rotor_thrust.shape[1] == 6
    metrics = {"status": "tracking-lost", "failure_time_s": 0.02}
    scene = _scene(result, model, params, np.array([0, 10, 30]), None, metrics, "", (6.0, 5.0), 80)
    assert scene.frames.rotors.shape == (3, 6, 3) and len(scene.bars) == 6
    # thrust bars point along each rotor's axis, length by thrust / thrust_max
    assert np.all(scene.frames.thrust_fraction > 0.2) and np.all(scene.frames.thrust_fraction < 1.0)
    assert "status" not in scene._caption(0.01)
    assert "status: tracking-lost at t = 0.020 s" in scene._caption(0.02)


def test_suffix_and_mp4(flight, paper, tmp_path):
    model, params = paper
    with pytest.raises(ValueError, match=r"\.gif or \.mp4") as err:
        check_video_path(tmp_path / "a.txt")
    assert "\n" not in str(err.value)
    try:
        import imageio_ffmpeg  # noqa: F401

        have_ffmpeg = True
    except ImportError:
        have_ffmpeg = shutil.which("ffmpeg") is not None
    if not have_ffmpeg:
        with pytest.raises(ValueError, match="extra 'video'") as err:
            animate(flight, model, params, tmp_path / "a.mp4", fps=5, end=0.2)
        assert "\n" not in str(err.value)
        assert not list(tmp_path.glob("*.mp4"))
        return
    path = animate(flight, model, params, tmp_path / "a.mp4", fps=5, end=0.2)
    assert path.stat().st_size > 1000 and path.read_bytes()[4:8] == b"ftyp"


def test_cli_animate(tmp_path, capsys):
    out = tmp_path / "sim"
    # 0.02 s: the rollout tests/test_cli.py's `simulate --duration 0.02` compiles too; played
    # at 0.07 simulated seconds per second, 20 fps is a frame every 3.5 ms of the log.
    argv = ["simulate", "--duration", "0.02", "--animate", "a.gif", "--animate-speed", "0.07", "--out", str(out)]
    code, stdout, err = run_cli(main, argv, capsys)
    assert code == 0, err
    lines = stdout.splitlines()
    assert "status ok" in lines[0] and lines[-1].startswith("animation at 20 fps")  # after the metrics
    with Image.open(out / "a.gif") as gif:
        assert gif.n_frames == 6  # 0 .. 0.0175 s (the log ends at 0.019 s)
    assert (out / "errors.png").exists() and (out / "metrics.json").exists()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--animate", "a.txt"], ".gif or .mp4"),
        (["--animate", "sub/a.gif"], "give a file name"),
        (["--frame", "0.1"], "--frame T needs --animate"),
        (["--animate", "a.gif", "--frame", "0.1"], "the still is a .png"),
        (["--animate", "a.png", "--frame", "1"], "after the end"),
        (["--animate", "a.gif", "--animate-fps", "0"], "--animate-fps"),
    ],
)
def test_cli_bad_animation_exits_2(argv, needle, tmp_path, capsys):
    out = tmp_path / "sim"
    code, _, err = run_cli(main, ["simulate", "--duration", "0.3", *argv, "--out", str(out)], capsys)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning:")]
    assert len(lines) == 1 and needle in lines[0], err
    assert not out.exists()
