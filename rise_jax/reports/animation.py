"""Watch a flight: a 3-D animation (GIF or MP4) or a still (PNG) of one logged rollout.

Every frame shows, in the world frame (z up, metres):

* the base (black square at p, the base CoM) with its body frame axes x, y, z in red,
  green and blue;
* the rotors, where the rotor set is known (:func:`animate`'s ``rotors``, a
  :class:`rise_jax.simulation.SimulationResult`'s realism profile, or the model's own
  ``[rotors]``): an arm from the base to each rotor, a ring in the rotor plane, and an
  orange bar along the rotor axis whose length is the rotor's logged thrust over its
  ``thrust_max``. A rollout with an ideal actuator logs no rotor thrusts
  (``Trajectory.rotor_thrust`` has zero columns): then the rotors are drawn without bars;
  without a known rotor set, none are drawn;
* the arm: a polyline from the base through every joint origin (dots), and the segment
  from the tool's link frame to the tool point;
* the tool point, a marker of the one colour :data:`TOOL_COLOUR` (no other artist uses it);
* the tool on the reference (``Trajectory.tool_desired``, grey dashed) and the CoM
  reference (``Trajectory.com_desired``, grey dotted) over the animated window, and the
  tool's logged path up to the frame (purple);
* the time, and from the failure time on, the rollout's failure status.

Positions come from the package's kinematics (:func:`rise_jax.physics.kinematics.link_frames`,
:func:`rise_jax.physics.kinematics.tool_position`), jitted and vmapped over the frames. The axes
limits are fixed for the whole animation (one cube around everything drawn), so a
moving body moves on screen.

Frames (:func:`frame_indices`): frame k shows simulated time ``start + k * speed / fps``
for k = 0, 1, ... while that time is at most ``end`` (default: the last logged time),
each drawn from the last logged row at or before its time. 0.5 s at 10 fps is 6 frames.

matplotlib (and Pillow, which it ships with) is imported by these functions, not by
``import rise_jax``. A GIF needs nothing else; an MP4 needs an ffmpeg binary: the one of
the ``video`` extra (``pip install rise_jax[video]``, imageio-ffmpeg) when installed,
else an ``ffmpeg`` on the PATH.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.files.output_files import write_figure
from rise_jax.physics.kinematics import euler_zyx_matrix, link_frames, tool_position

VIDEO_SUFFIXES = (".gif", ".mp4")
TOOL_COLOUR = "#ff00ff"  # the tool marker, and nothing else
DPI = 80
FIGSIZE = (6.0, 5.0)  # inches: 480 x 400 pixels at DPI


class FlightFrames(NamedTuple):
    """World-frame positions of what one animation draws, one row per frame (F frames, r rotors)."""

    t: np.ndarray  # (F,) s, the logged time of each frame's row
    index: np.ndarray  # (F,) the row of the log each frame shows
    base: np.ndarray  # (F, 3) m, p (the base CoM)
    base_rotation: np.ndarray  # (F, 3, 3), base frame -> world
    joints: np.ndarray  # (F, n, 3) m, joint origins o_i
    tool_anchor: np.ndarray  # (F, 3) m, origin of the tool's link frame (p for the base)
    tool: np.ndarray  # (F, 3) m, the tool point
    rotors: np.ndarray  # (F, r, 3) m, rotor centres
    rotor_axes: np.ndarray  # (F, r, 3), unit thrust directions
    thrust_fraction: np.ndarray | None  # (F, r) logged thrust / thrust_max; None: not logged


def frame_indices(t, fps: float, speed: float = 1.0, start: float = 0.0, end: float | None = None) -> np.ndarray:
    """Rows of a log with times ``t`` (S,) shown by the frames of an animation (see the module).

    Args:
        t: (S,) s, increasing.
        fps: frames per second of the animation (> 0).
        speed: simulated seconds per second of animation (> 0; 2: twice as fast).
        start, end: the simulated window, s; ``end`` defaults to (and is cut at) t[-1].
    Returns:
        (F,) int rows, F = floor((end - start) * fps / speed) + 1.
    Raises:
        ValueError: a non-positive fps or speed, or an empty window.
    """
    t = np.asarray(t, np.float64)
    if not (np.isfinite(fps) and fps > 0 and np.isfinite(speed) and speed > 0):
        raise ValueError(f"fps {fps} and speed {speed} must be positive and finite")
    if t.size == 0:
        raise ValueError("the trajectory has no rows")
    end = float(t[-1]) if end is None else min(float(end), float(t[-1]))
    if not start <= end:
        raise ValueError(f"the window {start:g}..{end:g} s is empty; the log covers {t[0]:g}..{t[-1]:g} s")
    step = speed / fps
    count = int(np.floor((end - start) / step + 1e-9)) + 1
    times = start + step * np.arange(count)
    # The last row at or before each time (a tolerance for times that land on a row).
    rows = np.searchsorted(t, times + 1e-9 * max(step, 1.0), side="right") - 1
    return np.clip(rows, 0, t.size - 1)


def _source(source, model):
    """(trajectory field getter, metrics dict or None, rotors or None, title) of a result,
    a Trajectory or a mapping of its fields (a loaded trajectory.npz)."""
    metrics, rotors, title = None, None, ""
    if hasattr(source, "trajectory") and hasattr(source, "settings"):  # a SimulationResult
        metrics, title = source.metrics, source.controller
        rotors = source.settings.realism.rotor_set(model)
        source = source.trajectory
    if isinstance(source, Mapping) or hasattr(source, "files"):  # dict or NpzFile

        def get(name):
            return np.asarray(source[name]) if name in source else None

    else:

        def get(name):
            value = getattr(source, name, None)
            return None if value is None else np.asarray(value)

    return get, metrics, rotors, title


def _kinematics(model, params, q):
    """Base rotations, joint origins, tool anchors and tool points of the rows q (F, 6 + n)."""
    link = model.n_joints if model.tool_link is None else int(model.tool_link)

    def one(q):
        tool = tool_position(model, params, q)
        if model.n_joints == 0:
            return euler_zyx_matrix(q[3:6]), jnp.zeros((0, 3), q.dtype), q[:3], tool
        frames = link_frames(model, params, q)
        anchor = q[:3] if link == 0 else frames.joint_origin[link - 1]
        return frames.base_rotation, frames.joint_origin, anchor, tool

    return tuple(np.asarray(x, np.float64) for x in jax.jit(jax.vmap(one))(jnp.asarray(q)))


def flight_frames(source, model, params, rows, rotors=None) -> FlightFrames:
    """The positions drawn at the log rows ``rows`` (see :func:`animate` for ``source``, ``rotors``)."""
    get, _, found, _ = _source(source, model)
    rotors = rotors if rotors is not None else found if found is not None else getattr(model, "rotors", None)
    rows = np.asarray(rows)
    q = get("q")[rows]
    rotation, joints, anchor, tool = _kinematics(model, params, q)
    base = q[:, :3].astype(np.float64)
    if rotors is None:
        centres = axes = np.zeros((rows.size, 0, 3))
        fraction = None
    else:
        centres = base[:, None, :] + np.einsum("fij,rj->fri", rotation, rotors.position)
        axes = np.einsum("fij,rj->fri", rotation, rotors.axis)
        thrust = get("rotor_thrust")
        logged = thrust is not None and thrust.ndim == 2 and thrust.shape[1] == rotors.count and rotors.count > 0
        fraction = thrust[rows] / np.maximum(np.asarray(rotors.thrust_max, np.float64), 1e-12) if logged else None
    return FlightFrames(get("t")[rows].astype(np.float64), rows, base, rotation, joints, anchor, tool,
                        centres, axes, fraction)  # fmt: skip


def _ring(centre, axis, radius, points=24):
    """(points + 1, 3) a circle of ``radius`` about ``centre`` in the plane normal to ``axis``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angle = np.linspace(0.0, 2.0 * np.pi, points + 1)
    return centre + radius * (np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * v)


class _Scene:
    """The figure and its artists; :meth:`draw` moves them to one frame."""

    def __init__(self, frames: FlightFrames, get, metrics, title, figsize, dpi):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.frames, self.metrics = frames, metrics or {}
        self.tool_path = np.asarray(get("tool"), np.float64)
        first, last = int(frames.index[0]), int(frames.index[-1])
        window = slice(first, last + 1)
        tool_ref, com_ref = get("tool_desired"), get("com_desired")
        self.fig = Figure(figsize=figsize, dpi=dpi)  # a fixed layout: "tight" would redo it every frame
        self.fig.subplots_adjust(left=0.02, right=0.92, bottom=0.07, top=0.93)
        FigureCanvasAgg(self.fig)
        ax = self.ax = self.fig.add_subplot(projection="3d")
        # Sizes of the base's drawing: from the reach of the arm and of the rotors.
        reach = np.concatenate([frames.joints, frames.tool[:, None], frames.rotors], axis=1) - frames.base[:, None]
        self.size = max(float(np.max(np.linalg.norm(reach, axis=-1), initial=0.0)), 0.1)
        rotor_arm = np.linalg.norm(frames.rotors[0] - frames.base[0], axis=-1) if frames.rotors.shape[1] else []
        self.ring_radius = 0.3 * float(np.min(rotor_arm)) if len(rotor_arm) else 0.0
        # Artists (lines only: Line3D has no depth shading, so the tool's colour stays exact).
        if tool_ref is not None:
            ax.plot(*tool_ref[window].T, ls="--", color="0.45", lw=1.0, label="tool reference")
        if com_ref is not None:
            ax.plot(*com_ref[window].T, ls=":", color="0.6", lw=1.0, label="CoM reference")
        (self.path,) = ax.plot([], [], [], color="tab:purple", lw=1.2, label="tool path")
        self.axes = [ax.plot([], [], [], color=c, lw=2.0)[0] for c in ("tab:red", "tab:green", "tab:blue")]
        (self.base,) = ax.plot([], [], [], ls="", marker="s", ms=7, color="black")
        count = frames.rotors.shape[1]
        self.rotor_arms = [ax.plot([], [], [], color="0.35", lw=1.5)[0] for _ in range(count)]
        self.rings = [ax.plot([], [], [], color="0.2", lw=1.0)[0] for _ in range(count)]
        thrusts = frames.thrust_fraction is not None
        self.bars = [ax.plot([], [], [], color="tab:orange", lw=3.0)[0] for _ in range(count if thrusts else 0)]
        (self.arm,) = ax.plot([], [], [], color="tab:brown", lw=2.5, label="arm")
        (self.joints,) = ax.plot([], [], [], ls="", marker="o", ms=5, color="tab:brown")
        (self.tool_link,) = ax.plot([], [], [], color="tab:brown", lw=2.5)
        (self.tool,) = ax.plot([], [], [], ls="", marker="o", ms=8, color=TOOL_COLOUR, label="tool")
        self.text = ax.text2D(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
        self._set_limits(frames, [x[window] for x in (tool_ref, com_ref) if x is not None])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        if title:
            self.fig.suptitle(title, fontsize=10)

    def _set_limits(self, frames, paths):
        points = [frames.base, frames.tool, self.tool_path[frames.index[0] : frames.index[-1] + 1], *paths]
        points += [frames.joints.reshape(-1, 3), frames.rotors.reshape(-1, 3)]
        everything = np.concatenate([p.reshape(-1, 3) for p in points])
        low, high = everything.min(axis=0), everything.max(axis=0)
        centre = 0.5 * (low + high)
        half = 0.5 * float(np.max(high - low)) + 0.25 * self.size
        for setter, c in zip((self.ax.set_xlim, self.ax.set_ylim, self.ax.set_zlim), centre):
            setter(c - half, c + half)
        self.ax.set_box_aspect((1.0, 1.0, 1.0))

    def draw(self, k: int):
        f = self.frames
        p, rotation = f.base[k], f.base_rotation[k]
        self.path.set_data_3d(*self.tool_path[f.index[0] : f.index[k] + 1].T)
        for line, column in zip(self.axes, rotation.T):
            line.set_data_3d(*np.stack([p, p + 0.5 * self.size * column]).T)
        self.base.set_data_3d([p[0]], [p[1]], [p[2]])
        for i, (arm, ring) in enumerate(zip(self.rotor_arms, self.rings)):
            centre, axis = f.rotors[k, i], f.rotor_axes[k, i]
            arm.set_data_3d(*np.stack([p, centre]).T)
            ring.set_data_3d(*_ring(centre, axis, self.ring_radius).T)
        for i, bar in enumerate(self.bars):
            centre = f.rotors[k, i]
            end = centre + 0.6 * self.size * max(float(f.thrust_fraction[k, i]), 0.0) * f.rotor_axes[k, i]
            bar.set_data_3d(*np.stack([centre, end]).T)
        chain = np.concatenate([p[None], f.joints[k]])
        self.arm.set_data_3d(*chain.T)
        self.joints.set_data_3d(*f.joints[k].T)
        self.tool_link.set_data_3d(*np.stack([f.tool_anchor[k], f.tool[k]]).T)
        self.tool.set_data_3d([f.tool[k, 0]], [f.tool[k, 1]], [f.tool[k, 2]])
        self.text.set_text(self._caption(float(f.t[k])))

    def _caption(self, t: float) -> str:
        text = f"t = {t:.2f} s"
        status, failed_at = self.metrics.get("status", "ok"), self.metrics.get("failure_time_s")
        if status != "ok" and failed_at is not None and t >= failed_at - 1e-12:
            text += f"\nstatus: {status} at t = {failed_at:.3f} s"
        return text


def _scene(source, model, params, rows, rotors, metrics, title, figsize, dpi) -> _Scene:
    get, found_metrics, _, found_title = _source(source, model)
    frames = flight_frames(source, model, params, rows, rotors)
    return _Scene(frames, get, metrics if metrics is not None else found_metrics, title or found_title, figsize, dpi)


def check_video_path(path) -> Path:
    """``path`` as a Path if an animation can be written there, else a one-line ValueError
    (a suffix other than .gif or .mp4; an .mp4 without an ffmpeg binary)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: an animation is a .gif or .mp4 file, not {suffix or 'a name without suffix'!r}")
    if suffix == ".mp4":
        _ffmpeg_path()
    return path


def _ffmpeg_path() -> str:
    """The ffmpeg binary: imageio-ffmpeg's when installed, else matplotlib's setting (PATH)."""
    with contextlib.suppress(ImportError):
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    import matplotlib
    from matplotlib.animation import FFMpegWriter

    if FFMpegWriter.isAvailable():
        return matplotlib.rcParams["animation.ffmpeg_path"]
    raise ValueError("no ffmpeg binary for .mp4: install the optional extra 'video' "
                     "(pip install 'rise_jax[video]', imageio-ffmpeg) or write a .gif")  # fmt: skip


def animate(source, model, params, path, fps: float = 20.0, speed: float = 1.0, start: float = 0.0,
            end: float | None = None, rotors=None, metrics: dict | None = None, title: str = "",
            figsize=FIGSIZE, dpi: int = DPI) -> Path:  # fmt: skip
    """Write an animation of a logged rollout, a GIF or an MP4 by the suffix of ``path``.

    Args:
        source: a :class:`rise_jax.simulation.SimulationResult`, a
            :class:`rise_jax.loop.rollout.Trajectory`, or a mapping of its fields (``np.load`` of
            a run's trajectory.npz).
        model, params: the :class:`rise_jax.robot.model.ArmModel` and
            :class:`rise_jax.robot.model.PhysicalParams` the kinematics use (the nominal ones do:
            the positions depend on the geometry only).
        path: the file to write (atomically), ``.gif`` or ``.mp4``.
        fps: frames per second; speed: simulated seconds per second of animation;
            start, end: the simulated window, s (see :func:`frame_indices`).
        rotors: the :class:`rise_jax.robot.rotors.Rotors` to draw; default a result's realism
            profile's rotor set, else the model's ``[rotors]``, else none.
        metrics: the metrics.json dict of the run, for the failure status in the caption;
            default a result's own.
        title: the figure's title; default a result's controller.
        figsize, dpi: inches and dots per inch of each frame (default 480 x 400 pixels).
    Returns:
        The path written.
    Raises:
        ValueError: one line: a bad suffix, no ffmpeg for an .mp4, or a bad window or fps.
    """
    path = check_video_path(path)
    get = _source(source, model)[0]
    rows = frame_indices(get("t"), fps, speed, start, end)
    scene = _scene(source, model, params, rows, rotors, metrics, title, figsize, dpi)
    from matplotlib import animation, rc_context

    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    if path.suffix.lower() == ".mp4":
        context = rc_context({"animation.ffmpeg_path": _ffmpeg_path()})
        writer_type = animation.FFMpegWriter
    else:
        context, writer_type = contextlib.nullcontext(), animation.PillowWriter
    try:
        with context:
            writer = writer_type(fps=fps)
            with writer.saving(scene.fig, str(partial), dpi):
                for k in range(rows.size):
                    scene.draw(k)
                    writer.grab_frame()
        os.replace(partial, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            partial.unlink()
    return path


def save_frame(source, model, params, t: float, path, rotors=None, metrics: dict | None = None,
               title: str = "", figsize=FIGSIZE, dpi: int = DPI) -> Path:  # fmt: skip
    """Write the still of the animation at simulated time ``t`` (s): the log's last row at or
    before ``t`` (the last row for a later ``t``), with the tool's path from the first row and the references over the whole
    log. The format is the suffix of ``path`` (.png, .svg, .pdf, ...); the other arguments
    are :func:`animate`'s."""
    t_log = np.asarray(_source(source, model)[0]("t"), np.float64)
    if not (np.isfinite(t) and t >= t_log[0]):
        raise ValueError(f"frame time {t:g} s is before the log's start, {t_log[0]:g} s")
    row = int(np.clip(np.searchsorted(t_log, t + 1e-9, side="right") - 1, 0, t_log.size - 1))
    rows = np.array([0, row, t_log.size - 1])
    scene = _scene(source, model, params, rows, rotors, metrics, title, figsize, dpi)
    scene.draw(1)
    return write_figure(path, scene.fig, dpi=dpi)
