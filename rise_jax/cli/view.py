"""``rise-jax view RUN_DIR``: replay a run's trajectory.npz in MuJoCo's passive viewer.

RUN_DIR is a ``rise-jax simulate`` folder, a ``rise-jax montecarlo --keep-worst`` folder
(its worst draw, or the one --draw names), or one of its ``worst/draw_<i>`` folders. The
arm is the model the run used: the ``model`` of the folder's metrics.json, else the
``--model`` of its run.json (relative to the folder the run was started in), else the
paper's arm; --model overrides it. The scene is the model's MJCF (rise_jax.robot.mjcf) with
shapes added to see it by: a box for the base, a capsule per link, the tool point (red)
and its reference (green, where the run logged it).

The viewer needs a display and MuJoCo (the ``viewer`` extra). Without a display the
command exits 2 with one line; ``rise-jax simulate --animate flight.gif`` draws the same
flight into a file instead.
"""

from __future__ import annotations

import json
import os
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from rise_jax.cli import common
from rise_jax.files.output_files import RUN_MARKER
from rise_jax.loop.problem import resolve_model
from rise_jax.reports.animation import frame_indices
from rise_jax.robot.mjcf import lift_zero_moments, to_mjcf

TRAJECTORY = "trajectory.npz"
NO_DISPLAY_HINT = "(use rise-jax simulate --animate flight.gif instead)"


# --- from trajectory rows to MuJoCo ----------------------------------------------------------


def euler_zyx_quaternion(phi) -> np.ndarray:
    """Unit quaternions (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), phi (..., 3) rad.

    The product q_z(yaw) q_y(pitch) q_x(roll) of the three half-angle rotations, so it
    equals :func:`rise_jax.physics.kinematics.euler_zyx_matrix` (tested through MuJoCo).
    """
    half = 0.5 * np.asarray(phi, np.float64)
    cr, cp, cy = np.cos(half[..., 0]), np.cos(half[..., 1]), np.cos(half[..., 2])
    sr, sp, sy = np.sin(half[..., 0]), np.sin(half[..., 1]), np.sin(half[..., 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def trajectory_qpos(q) -> np.ndarray:
    """MuJoCo qpos rows of the MJCF model (rise_jax.robot.mjcf) for trajectory rows q (F, 6 + n).

    qpos = [p (3); quaternion of the ZYX Euler angles (w, x, y, z); joint angles (n)]: the
    free body is the base CoM frame, so p carries over as it is. Rows that are not finite
    (a diverged rollout's) repeat the last finite row before them (the first finite row
    at the start).
    """
    q = np.array(q, np.float64, ndmin=2)
    finite = np.all(np.isfinite(q), axis=1)
    if not finite.any():
        raise ValueError("the trajectory has no finite row")
    last = np.maximum.accumulate(np.where(finite, np.arange(len(q)), -1))
    q = q[np.where(last < 0, int(np.argmax(finite)), last)]
    return np.concatenate([q[:, :3], euler_zyx_quaternion(q[:, 3:6]), q[:, 6:]], axis=1)


def viewer_mjcf(model, params) -> str:
    """The MJCF of (model, params) (:func:`rise_jax.robot.mjcf.to_mjcf`, zero moments lifted) with
    shapes to see: a base box, a capsule per link to the next joint (the last one to the
    tool point), a site ``tool`` at the tool point, a mocap body ``target`` (the logged
    reference of the tool point), a floor and a light. The shapes have no mass and no
    contacts, so the bodies' kinematics are those of the model."""
    lifted = params._replace(
        base_inertia=lift_zero_moments(params.base_inertia),
        link_inertia=np.stack([lift_zero_moments(i) for i in np.asarray(params.link_inertia)]),
    )
    root = ET.fromstring(to_mjcf(model, lifted))
    n = model.n_joints
    reach = float(np.sum(np.linalg.norm(np.asarray(model.origin_xyz), axis=1))) if n else 0.0
    size = max(0.05, 0.25 * max(reach, 0.2))  # base half-width, m
    radius = 0.15 * size
    visual = {"contype": "0", "conaffinity": "0", "density": "0", "group": "1"}
    world = root.find("worldbody")
    world.insert(0, ET.Element("light", pos="0 0 6", dir="0 0 -1", directional="true"))
    world.insert(0, ET.Element("geom", name="floor", type="plane", size="5 5 0.05", pos="0 0 -1",
                               rgba="0.85 0.85 0.85 1", **visual))  # fmt: skip
    bodies = {b.get("name"): b for b in root.iter("body")}
    ET.SubElement(bodies["base"], "geom", name="base", type="box", size=f"{size!r} {size!r} {0.2 * size!r}",
                  rgba="0.3 0.3 0.35 1", **visual)  # fmt: skip
    link = n if model.tool_link is None else int(model.tool_link)
    offset = np.zeros(3) if model.tool_offset is None else np.asarray(model.tool_offset, np.float64)
    for i in range(n):
        end = np.asarray(model.origin_xyz[i + 1], np.float64) if i + 1 < n else offset if link == n else np.zeros(3)
        body = bodies[f"link{i + 1}"]
        if np.linalg.norm(end) > 1e-9:
            ET.SubElement(body, "geom", name=f"link{i + 1}", type="capsule", size=repr(radius),
                          fromto="0 0 0 " + " ".join(repr(float(x)) for x in end), rgba="0.9 0.6 0.1 1", **visual)  # fmt: skip
        else:
            ET.SubElement(body, "geom", name=f"link{i + 1}", type="sphere", size=repr(1.5 * radius),
                          rgba="0.9 0.6 0.1 1", **visual)  # fmt: skip
    holder = bodies["base" if link == 0 else f"link{link}"]
    ET.SubElement(holder, "site", name="tool", type="sphere", size=repr(1.2 * radius),
                  pos=" ".join(repr(float(x)) for x in offset), rgba="0.85 0.1 0.1 1")  # fmt: skip
    target = ET.SubElement(world, "body", name="target", mocap="true")
    ET.SubElement(target, "geom", name="target", type="sphere", size=repr(radius), rgba="0.1 0.7 0.2 0.6", **visual)
    return ET.tostring(root, encoding="unicode")


# --- the run folder ---------------------------------------------------------------------------


def find_trajectory(run_dir, draw: int | None = None) -> Path:
    """The folder holding the trajectory.npz that ``RUN_DIR`` (and ``--draw``) name; UsageError if none."""
    folder = Path(run_dir)
    if not folder.is_dir():
        raise common.UsageError(f"{folder}: no such run folder")
    worst = folder / "worst"
    if draw is not None:
        found = sorted(worst.glob(f"**/draw_{draw}/{TRAJECTORY}"))
        if not found:
            raise common.UsageError(
                f"{folder}: no worst/draw_{draw}/{TRAJECTORY} (montecarlo --keep-worst writes them)"
            )
        return found[0].parent
    if (folder / TRAJECTORY).is_file():
        return folder
    ranking = worst / "worst.json"
    if ranking.is_file():
        with open(ranking) as f:
            rows = [row for rows in json.load(f)["controllers"].values() for row in rows]
        if rows:
            chosen = folder / min(rows, key=lambda r: r["rank"])["folder"]
            common.say(f"replaying the worst draw, {chosen.relative_to(folder)} (--draw I for another)")
            return chosen
    raise common.UsageError(f"{folder}: no {TRAJECTORY} here (give a rise-jax simulate folder, or a montecarlo "
                            "folder with worst/ from --keep-worst)")  # fmt: skip


def _read_json(path: Path) -> dict:
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def recorded_model(folder: Path) -> str | None:
    """The model file the run in ``folder`` used (None: the paper's arm), from its metrics.json
    (``model``), else from the nearest run.json's argv (``--model``) and working folder."""
    model = _read_json(folder / "metrics.json").get("model")
    if isinstance(model, str):
        return None if model == "paper" else model
    for place in (folder, *folder.resolve().parents[:3]):
        record = _read_json(place / RUN_MARKER)
        if not record:
            continue
        argv = [str(a) for a in record.get("argv", [])]
        value = next((a.split("=", 1)[1] for a in argv if a.startswith("--model=")), None)
        if value is None and "--model" in argv[:-1]:
            value = argv[argv.index("--model") + 1]
        if value is None:
            return None
        path = Path(value)
        if not path.is_absolute() and record.get("cwd"):
            path = Path(record["cwd"]) / path
        return str(path)
    return None


def display_problem() -> str | None:
    """Why no window can open here (None: one may): on Linux, neither $DISPLAY nor $WAYLAND_DISPLAY."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "$DISPLAY is not set"
    return None


# --- the command --------------------------------------------------------------------------------


def add_arguments(p) -> None:
    p.add_argument(
        "run_dir", metavar="RUN_DIR", help="a simulate folder, a montecarlo folder with worst/, or worst/draw_<i>"
    )
    p.add_argument("--draw", type=common.nonnegative_int, default=None, metavar="I",
                   help="in a montecarlo folder: replay worst/draw_<I> (default: the worst draw)")  # fmt: skip
    p.add_argument("--model", default=None, help="model file, TOML or URDF (default: the one the run recorded)")
    p.add_argument("--speed", type=common.positive_float, default=1.0, help="simulated seconds per second")
    p.add_argument("--fps", type=common.positive_float, default=60.0, help="frames per second shown")
    p.add_argument("--loop", action="store_true", help="play again from the start until the window is closed")


def _import_mujoco():
    try:
        import mujoco
        import mujoco.viewer
    except ImportError:
        raise common.UsageError(
            "MuJoCo is not installed: install the viewer extra (pip install 'rise_jax[viewer]')"
        ) from None
    return mujoco


def prepare(args):
    folder = find_trajectory(args.run_dir, args.draw)
    try:
        log = np.load(folder / TRAJECTORY)
        t, q = np.asarray(log["t"], np.float64), np.asarray(log["q"], np.float64)
        target = np.asarray(log["tool_desired"], np.float64) if "tool_desired" in log.files else None
    except (OSError, ValueError, KeyError) as exc:
        raise common.UsageError(f"{folder / TRAJECTORY}: not a rise-jax trajectory ({exc})") from None
    model_file = args.model if args.model is not None else recorded_model(folder)
    mujoco = _import_mujoco()
    problem = display_problem()
    if problem:
        raise common.UsageError(f"no display: {problem}; the viewer needs a window {NO_DISPLAY_HINT}")
    model, nominal = common.usage(resolve_model, model_file)
    if q.ndim != 2 or q.shape[1] != model.n_dof:
        raise common.UsageError(f"{folder / TRAJECTORY}: rows of {q.shape[-1]} coordinates, but the model "
                                f"{model.name!r} has {model.n_dof}; pass the run's --model")  # fmt: skip
    qpos = common.usage(trajectory_qpos, q)
    rows = common.usage(frame_indices, t, args.fps, args.speed)

    def work(_out) -> int:
        mj_model = mujoco.MjModel.from_xml_string(viewer_mjcf(model, nominal))
        data = mujoco.MjData(mj_model)
        try:
            viewer = mujoco.viewer.launch_passive(mj_model, data, show_left_ui=False, show_right_ui=False)
        except Exception as exc:  # noqa: BLE001 -- GLFW/OpenGL errors have no common type
            raise common.UsageError(
                f"no display: the viewer could not open a window ({exc}) {NO_DISPLAY_HINT}"
            ) from None
        print(f"replaying {folder / TRAJECTORY}: {t[-1]:.2f} s at {args.speed:g}x; close the window to stop")
        with viewer:
            while viewer.is_running():
                start = time.perf_counter()
                for k, row in enumerate(rows):
                    if not viewer.is_running():
                        break
                    with viewer.lock():
                        data.qpos[:] = qpos[row]
                        if target is not None:
                            data.mocap_pos[0] = target[row]
                        mujoco.mj_kinematics(mj_model, data)
                    viewer.sync()
                    time.sleep(max(0.0, start + k / args.fps - time.perf_counter()))
                if not args.loop:
                    while viewer.is_running():
                        time.sleep(0.05)
        return 0

    return work


COMMAND = common.Command(
    name="view",
    help="replay a run's trajectory.npz in MuJoCo's viewer",
    description=__doc__,
    add_arguments=add_arguments,
    prepare=prepare,
    output="none",
)
