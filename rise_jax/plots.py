"""Tracking-error plots for the CLI (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_tracking_errors(trajectories: dict, path, title: str = "") -> None:
    """Left: CoM position errors x, y, z; right: attitude errors roll, pitch, yaw."""
    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for label, traj in trajectories.items():
        t = np.asarray(traj.t)
        e_p = np.asarray(traj.com) - np.asarray(traj.com_desired)
        e_phi = np.asarray(traj.q)[:, 3:6] - np.asarray(traj.q_f_desired)[:, 1:4]
        for i, name in enumerate("xyz"):
            axes[i, 0].plot(t, e_p[:, i], label=label)
            axes[i, 0].set_ylabel(f"e_p,{name} [m]")
        for i, name in enumerate(("roll", "pitch", "yaw")):
            axes[i, 1].plot(t, e_phi[:, i], label=label)
            axes[i, 1].set_ylabel(f"e_{name} [rad]")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend()
    fig.suptitle(title or "tracking errors (p: CoM of the whole system)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
