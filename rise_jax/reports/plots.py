"""Tracking-error figures (matplotlib, no display needed).

Figures are built with :class:`matplotlib.figure.Figure`, not pyplot, so plotting neither
selects a backend for the whole process (a notebook keeps its own) nor leaves figures
open; matplotlib is imported on the first plot, so ``import rise_jax`` does not load it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rise_jax.files.output_files import write_figure

DPI = 110


def _margins(fig, rows: int, columns: int, left=1.0, right=0.2, bottom=0.55, top=0.75, gap=1.2, vgap=0.45) -> None:
    """Fixed margins and gaps between the panels, in inches: room for tick labels such as
    "-0.00025", the axis labels and the titles.

    Drawn in one pass: ``layout="tight"`` measures every label by drawing the figure an
    extra time first, half the time of a figure of 15 000-step traces.
    """
    width, height = fig.get_size_inches()
    panel_w = (width - left - right - (columns - 1) * gap) / columns
    panel_h = (height - bottom - top - (rows - 1) * vgap) / rows
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height,
                        wspace=gap / panel_w, hspace=vgap / panel_h)  # fmt: skip


def tracking_errors(traj) -> dict[str, np.ndarray]:
    """Errors actual - desired of one trajectory, one row per control step.

    Returns ``{"t": (S,) s, "com": (S, 3) m, "attitude": (S, 3) rad, "joints": (S, n) rad}``;
    the CoM is the whole system's, the desired roll and pitch are eq. (9)'s.
    """
    q, desired = np.asarray(traj.q), np.asarray(traj.q_f_desired)
    return {
        "t": np.asarray(traj.t),
        "com": np.asarray(traj.com) - np.asarray(traj.com_desired),
        "attitude": q[:, 3:6] - desired[:, 1:4],
        "joints": q[:, 6:] - desired[:, 4:],
    }


def plot_tracking_errors(trajectories: dict, path, title: str = "") -> Path:
    """One column each of CoM position errors (x, y, z), attitude errors (roll, pitch, yaw)
    and joint errors (one panel per joint), against time; one line per trajectory.

    ``trajectories`` maps a legend label to a :class:`rise_jax.loop.rollout.Trajectory` (every
    one of the same arm). Written atomically to ``path``; returns it.
    """
    from matplotlib.figure import Figure

    errors = {label: tracking_errors(traj) for label, traj in trajectories.items()}
    n_joints = next(iter(errors.values()))["joints"].shape[1] if errors else 0
    columns = [
        ("com", "CoM position", [f"e_p,{axis} [m]" for axis in "xyz"]),
        ("attitude", "attitude", [f"e_{name} [rad]" for name in ("roll", "pitch", "yaw")]),
    ]
    if n_joints:
        columns.append(("joints", "joints", [f"e_joint{j + 1} [rad]" for j in range(n_joints)]))
    rows = max(len(labels) for _, _, labels in columns)
    fig = Figure(figsize=(4.6 * len(columns), 1.0 + 2.0 * rows))
    axes = fig.subplots(rows, len(columns), sharex=True, squeeze=False)
    _margins(fig, rows, len(columns))
    for col, (key, heading, labels) in enumerate(columns):
        axes[0, col].set_title(heading)
        for row, ylabel in enumerate(labels):
            ax = axes[row, col]
            for label, e in errors.items():
                ax.plot(e["t"], e[key][:, row], label=label)
            ax.set_ylabel(ylabel)
        for row in range(len(labels), rows):
            axes[row, col].set_visible(False)
        bottom = axes[len(labels) - 1, col]
        bottom.set_xlabel("t [s]")
        bottom.tick_params(labelbottom=True)  # sharex hides it on all but the grid's last row
    axes[0, 0].legend()
    fig.suptitle(title or "tracking errors (p: CoM of the whole system)")
    return write_figure(path, fig, dpi=DPI)


def plot_tool_path(trajectories: dict, path, title: str = "") -> Path:
    """The tool point's path against its reference path, seen from the side (x-z) and
    from above (x-y); one line per trajectory, the reference dashed."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 4.2))
    side, top = fig.subplots(1, 2)
    _margins(fig, 1, 2, top=0.8, gap=1.0)
    for label, traj in trajectories.items():
        tool, desired = np.asarray(traj.tool), np.asarray(traj.tool_desired)
        for ax, (i, j) in ((side, (0, 2)), (top, (0, 1))):
            (line,) = ax.plot(tool[:, i], tool[:, j], label=f"{label}: tool")
            ax.plot(desired[:, i], desired[:, j], ls="--", color=line.get_color(), alpha=0.7, label=f"{label}: reference")
    for ax, (a, b), name in ((side, "xz", "side"), (top, "xy", "top")):
        ax.set_xlabel(f"{a} [m]")
        ax.set_ylabel(f"{b} [m]")
        ax.set_title(f"tool path ({name})")
        ax.set_aspect("equal", adjustable="datalim")
    side.legend(fontsize=7)
    fig.suptitle(title or "tool point (the model's [tool])")
    return write_figure(path, fig, dpi=DPI)


def plot_rotors(trajectory, rotors, path, title: str = "") -> Path:
    """Each rotor's thrust setpoint (the allocation) and actual thrust (after the motor
    lag) against time, with the rotor's thrust limits dashed; one panel per rotor."""
    from matplotlib.figure import Figure

    t = np.asarray(trajectory.t)
    setpoint, thrust = np.asarray(trajectory.rotor_setpoint), np.asarray(trajectory.rotor_thrust)
    count = setpoint.shape[1]
    columns = 2 if count > 3 else 1
    rows = -(-count // columns)
    fig = Figure(figsize=(4.6 * columns, 0.8 + 1.6 * rows), layout="tight")
    axes = fig.subplots(rows, columns, sharex=True, squeeze=False).ravel()
    for i in range(count):
        ax = axes[i]
        ax.plot(t, setpoint[:, i], lw=0.8, label="setpoint")
        ax.plot(t, thrust[:, i], lw=0.8, label="thrust")
        for limit in (rotors.thrust_min[i], rotors.thrust_max[i]):
            ax.axhline(limit, ls="--", color="k", lw=0.7)
        ax.set_ylabel(f"rotor {i + 1} [N]")
    for ax in axes[count:]:
        ax.set_visible(False)
    for ax in axes[max(count - columns, 0) : count]:
        ax.set_xlabel("t [s]")
        ax.tick_params(labelbottom=True)
    axes[0].legend(fontsize=7)
    fig.suptitle(title or "rotor thrusts against their limits (dashed)")
    return write_figure(path, fig, dpi=DPI)
