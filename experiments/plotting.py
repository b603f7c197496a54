"""Plotting helpers for the paper-style figures (matplotlib, Agg backend: no display needed).

Line styles follow section V of the paper: RISE black dashed, DOB red dotted, ASMC blue
dash-dot. Further gain sets of RISE (e.g. tuned gains) are drawn solid in green / grey.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PAPER_STYLES = {
    "rise": {"color": "black", "linestyle": "--", "linewidth": 1.4},
    "dob": {"color": "red", "linestyle": ":", "linewidth": 1.6},
    "asmc": {"color": "blue", "linestyle": "-.", "linewidth": 1.2},
}
EXTRA_COLORS = ("tab:green", "grey", "tab:olive", "darkgrey", "seagreen")
DESIRED_STYLE = {"color": "grey", "linestyle": "-", "linewidth": 0.8}


def controller_style(controller: str) -> dict:
    """The paper's line style of a controller (a copy, safe to modify)."""
    return dict(PAPER_STYLES.get(controller, {"color": "tab:purple", "linestyle": "-", "linewidth": 1.2}))


def extra_style(index: int) -> dict:
    """Solid green/grey style of the ``index``-th additional gain set."""
    return {"color": EXTRA_COLORS[index % len(EXTRA_COLORS)], "linestyle": "-", "linewidth": 1.1}


@dataclass
class Run:
    """One closed-loop run to plot. Arrays are numpy, one row per sample."""

    label: str
    style: dict
    t: np.ndarray  # (S,) s
    position_error: np.ndarray  # (S, 3) m
    attitude_error: np.ndarray  # (S, 3) rad
    xy: np.ndarray  # (S, 2) m, traversed x-y of the CoM
    note: str = ""  # appended to the legend entry, e.g. "failed at 3.2 s"
    extra: dict = field(default_factory=dict)

    @property
    def legend(self) -> str:
        return f"{self.label} ({self.note})" if self.note else self.label


def error_figure(runs: list[Run], path, title: str, time_unit: str = "s"):
    """Figs. 2-3 layout: left column e_p x/y/z, right column e_phi roll/pitch/yaw."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    position_labels = [r"$e_{p,x}$ [m]", r"$e_{p,y}$ [m]", r"$e_{p,z}$ [m]"]
    attitude_labels = [r"$e_{\phi,\mathrm{roll}}$ [rad]", r"$e_{\phi,\mathrm{pitch}}$ [rad]", r"$e_{\phi,\mathrm{yaw}}$ [rad]"]
    for run in runs:
        for i in range(3):
            axes[i, 0].plot(run.t, run.position_error[:, i], label=run.legend, **run.style)
            axes[i, 1].plot(run.t, run.attitude_error[:, i], label=run.legend, **run.style)
    for i in range(3):
        axes[i, 0].set_ylabel(position_labels[i])
        axes[i, 1].set_ylabel(attitude_labels[i])
        for ax in axes[i]:
            ax.grid(True, linewidth=0.3, alpha=0.6)
            ax.axhline(0.0, color="grey", linewidth=0.5)
    for ax in axes[-1]:
        ax.set_xlabel(f"time [{time_unit}]")
    if runs:
        t_end = max(float(r.t[-1]) for r in runs if len(r.t))
        axes[0, 0].set_xlim(0.0, t_end)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 1].legend(loc="upper right", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


@dataclass
class TrajectoryPanel:
    title: str
    desired_xy: np.ndarray  # (S, 2)
    runs: list[Run]


def trajectory_figure(panels: list[TrajectoryPanel], path, title: str):
    """Fig. 4 layout: one x-y panel per scenario, desired path thin grey solid, equal aspect."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5.2), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        desired = np.asarray(panel.desired_xy)
        spread = np.ptp(desired, axis=0).max() if len(desired) else 0.0
        if spread < 1e-9:  # a set point: draw it as a marker
            ax.plot(desired[:1, 0], desired[:1, 1], marker="+", markersize=12, label="desired", **DESIRED_STYLE)
        else:
            ax.plot(desired[:, 0], desired[:, 1], label="desired", **DESIRED_STYLE)
        for run in panel.runs:
            ax.plot(run.xy[:, 0], run.xy[:, 1], label=run.legend, **run.style)
            ax.plot(run.xy[:1, 0], run.xy[:1, 1], marker="o", markersize=3, color=run.style.get("color", "k"))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(panel.title, fontsize=10)
        ax.grid(True, linewidth=0.3, alpha=0.6)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
