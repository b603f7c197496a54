"""Controller gains: one JSON file format for every controller, read, written and validated.

A gains file is ``{"controller": "rise", "K_up": [6, 6], ..., "rho_u": 0.1}``: every
matrix gain is diagonal and stored as its diagonal. Entries belong to the
underactuated channels u = (x, y) (length 2), the fully actuated channels
f = (z, roll, pitch, yaw, joint1..n) (length 4 + n), or are scalars. In memory the
gains are a dict of arrays -- a pytree, so the tuner differentiates and vmaps it.
"""

from __future__ import annotations

import functools
import json
import warnings
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.controllers import CONTROLLERS, ControlSettings, gain_spec
from rise_jax.controllers.spec import channel_names
from rise_jax.files.output_files import write_text
from rise_jax.physics.dynamics import mass_matrix, zero_pose_mass_diagonal
from rise_jax.robot.model import paper_model
from rise_jax.scenarios.references import paper_scenario

# Derived from the controller modules' GAIN_SPECs (rise_jax.controllers.spec).
GAIN_SPECS: dict[str, dict[str, str]] = {name: gain_spec(name).groups for name in CONTROLLERS}
DEFAULT_FILES = {name: gain_spec(name).default_file for name in CONTROLLERS}
PAPER_JOINTS = 2  # the shipped files are written for the paper's 2-joint arm


class GainsError(ValueError):
    """A gains file or dict that cannot be used; the message says what and how to fix it."""


# The controller settings a gains file may carry in its "control" entry: the roll/pitch
# command filter its gains were tuned with. Gains tuned for a vehicle whose motion capture
# arrives at 120 Hz with a slower, filtered attitude reference fail with the default
# filter, so the file states the filter and every command flies the gains with it.
CONTROL_KEYS = ("filter_wn", "filter_zeta", "attitude_reference")


def control_block(raw: dict, source: str = "<gains>") -> dict:
    """The validated "control" entry of a parsed gains file ({} when it has none)."""
    block = raw.get("control", {})
    if not isinstance(block, dict):
        raise GainsError(f"{source}: entry control must be an object such as {{\"filter_wn\": 20.0}}, got {block!r}")
    unknown = [k for k in block if k not in CONTROL_KEYS]
    if unknown:
        raise GainsError(f"{source}: entry control: unknown keys {', '.join(unknown)}; use {', '.join(CONTROL_KEYS)}")
    for key, value in block.items():
        numeric = key != "attitude_reference"
        if numeric and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise GainsError(f"{source}: entry control.{key} must be a number, got {value!r}")
        try:
            ControlSettings(**{key: float(value) if numeric else value})
        except (ValueError, TypeError, OverflowError) as exc:
            raise GainsError(f"{source}: entry control.{key}: {exc}") from None
    return {k: float(v) if k != "attitude_reference" else v for k, v in block.items()}


def control_of(settings: ControlSettings) -> dict:
    """The "control" entry that records ``settings``: the keys that differ from the defaults."""
    default = ControlSettings()
    return {k: getattr(settings, k) for k in CONTROL_KEYS if getattr(settings, k) != getattr(default, k)}


def validate_gains(controller: str, raw: dict, n_joints: int, source: str = "<gains>") -> dict:
    """Check names, lengths and positivity; return a dict of float64 numpy arrays."""
    if not isinstance(controller, str) or controller not in GAIN_SPECS:
        raise GainsError(f"{source}: unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    spec = gain_spec(controller)
    missing = [k for k in spec.names if k not in raw]
    if missing:
        raise GainsError(f"{source}: {controller} gains missing entries: {', '.join(missing)}")
    unknown = [k for k in raw if k not in spec.names and k not in ("controller", "control")]
    if unknown:
        raise GainsError(f"{source}: unknown entries for {controller}: {', '.join(unknown)}")
    gains = {}
    for gain in spec.gains:
        name = gain.name
        if not _numeric(raw[name]):
            raise GainsError(f"{source}: entry {name} must be numbers, got {raw[name]!r}")
        try:
            value = np.asarray(raw[name], dtype=np.float64)
        except OverflowError:  # a JSON integer beyond a float's range
            raise GainsError(f"{source}: entry {name} must be finite, got an integer beyond a float's range") from None
        except (TypeError, ValueError):
            raise GainsError(f"{source}: entry {name} must be numbers, got {raw[name]!r}") from None
        shape = spec.shape(name, n_joints)
        if gain.scalar:
            if value.ndim != 0:
                raise GainsError(f"{source}: entry {name} must be a single number, got {raw[name]!r}")
        elif value.shape != shape:
            raise GainsError(
                f"{source}: entry {name} must have {shape[0]} entries "
                f"({', '.join(channel_names(n_joints)[gain.group])}), got {value.size}; write gains for this model "
                f"with `rise-jax gains --controller {controller} --model FILE --out gains.json`"
            )
        if not np.all(np.isfinite(value)) or (gain.positive and np.any(value <= 0)):
            what = "positive and finite" if gain.positive else "finite"
            raise GainsError(f"{source}: entry {name} must be {what}, got {value.tolist()}")
        gains[name] = value
    return gains


def _numeric(value) -> bool:
    """Numbers, lists of numbers or numeric arrays -- not booleans or strings (JSON typos)."""
    if isinstance(value, list):
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if isinstance(value, (bool, str)) or value is None:
        return False
    if isinstance(value, (int, float)):
        return True
    return np.asarray(value).dtype.kind in "fiu"


# Theorem 2 (section IV-B) needs 2 Lambda_2 > I: every diagonal entry of these gains above 1/2.
# The gains whose spec marks them ``theorem2``: RISE's Lambda_2 (the theorem is about RISE).
THEOREM2_GAINS = tuple(name for controller in CONTROLLERS for name in gain_spec(controller).theorem2_gains)
THEOREM2_LAMBDA2_BOUND = 0.5
# Relative margin a tuner keeps above the bound, so rounding never lands an iterate on it.
THEOREM2_MARGIN = 0.02


def theorem2_holds(lambda2):
    """Theorem 2's condition 2 Lambda_2,i > 1, elementwise (numpy bools; False for nan)."""
    return np.asarray(lambda2) > THEOREM2_LAMBDA2_BOUND


def theorem2_floor(margin: float = THEOREM2_MARGIN) -> float:
    """The lower bound on Lambda_2 entries that keeps Theorem 2 with a relative ``margin``."""
    return THEOREM2_LAMBDA2_BOUND * (1 + margin)


def theorem2_violations(controller: str, gains: dict, n_joints: int) -> list[str]:
    """Entries where Theorem 2's 2 Lambda_2 > I fails (RISE only), e.g. ['Lambda_f2[joint1]=0.1']."""
    if controller not in CONTROLLERS:
        return []
    spec = gain_spec(controller)
    names = channel_names(n_joints)
    bad = []
    for key in spec.theorem2_gains:
        for channel, value in zip(names[spec.gain(key).group], np.asarray(gains[key])):
            if not theorem2_holds(value):
                bad.append(f"{key}[{channel}]={value:g}")
    return bad


def warn_theorem2(controller: str, gains: dict, n_joints: int) -> None:
    bad = theorem2_violations(controller, gains, n_joints)
    if bad:
        warnings.warn(
            "gains violate Theorem 2's condition 2*Lambda_2 > 1 on: " + ", ".join(bad),
            stacklevel=3,
        )


def load_gains(path, n_joints: int, controller: str | None = None, warn: bool = True) -> tuple[str, dict]:
    """Read a gains file -> (controller, gains as jnp arrays). Raises GainsError.

    The file's "control" entry, if any, is checked here and read by :func:`load_gains_control`.
    """
    raw = _read_gains_json(path)
    path = Path(path)
    file_controller = raw.get("controller", controller)
    if file_controller is None:
        raise GainsError(f"{path}: missing entry 'controller' (one of {', '.join(CONTROLLERS)})")
    if controller is not None and file_controller != controller:
        raise GainsError(f"{path}: gains are for {file_controller!r}, but controller {controller!r} was asked for")
    gains = validate_gains(file_controller, raw, n_joints, source=str(path))
    control_block(raw, str(path))
    if warn:
        warn_theorem2(file_controller, gains, n_joints)
    return file_controller, {k: jnp.asarray(v) for k, v in gains.items()}


def load_gains_control(path) -> dict:
    """The controller settings a gains file carries (its "control" entry; {} when none)."""
    return control_block(_read_gains_json(path), str(path))


def _read_gains_json(path) -> dict:
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as exc:
        raise GainsError(f"{path}: cannot read gains file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise GainsError(f"{path}: not a UTF-8 text file") from None
    except json.JSONDecodeError as exc:
        raise GainsError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except ValueError as exc:  # an integer beyond Python's 4300-digit conversion limit
        raise GainsError(f"{path}: a number in this gains file is out of range ({exc})") from None
    if not isinstance(raw, dict):
        raise GainsError(f"{path}: a gains file is a JSON object of named entries")
    return raw


def gains_to_json(controller: str, gains: dict, control: dict | None = None) -> str:
    """The text of a gains file (the format :func:`load_gains` reads); ``control``: its
    "control" entry (written when not empty; see :data:`CONTROL_KEYS`)."""
    if controller not in GAIN_SPECS:
        raise GainsError(f"unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    doc = {"controller": controller}
    for name in gain_spec(controller).names:
        value = np.asarray(gains[name], dtype=np.float64)
        doc[name] = float(value) if value.ndim == 0 else [float(v) for v in value]
    if control:
        doc["control"] = control_block({"control": dict(control)})
    return json.dumps(doc, indent=2) + "\n"


def save_gains(path, controller: str, gains: dict, control: dict | None = None) -> None:
    """Write gains in the format :func:`load_gains` reads (atomically: never half a file)."""
    write_text(path, gains_to_json(controller, gains, control))


# Gains whose entries are forces or torques (they scale with the channel's inertia); the
# others are bandwidths or filter constants (1/s, 1/s^2, s), independent of the inertia.
INPUT_LEVEL_GAINS = {name: gain_spec(name).input_level_gains for name in CONTROLLERS}


def _shipped(controller: str) -> dict:
    if controller not in DEFAULT_FILES:
        raise GainsError(f"unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    text = (resources.files("rise_jax.data") / "gains" / DEFAULT_FILES[controller]).read_text()
    return validate_gains(controller, json.loads(text), PAPER_JOINTS, source=DEFAULT_FILES[controller])


# --- effective inertias: the mass-matrix diagonal at the poses the arm is used at ---------

INERTIA_STATISTICS = ("median", "min", "max")
DEFAULT_INERTIA_STATISTIC = "median"
RANGE_SAMPLES = 200  # times at which a scenario's joint reference is sampled
PAPER_RANGE_DURATION = 15.0  # s: the horizon the paper's scenario 2 (Table I's gains) is run over


class InertiaRule(NamedTuple):
    """How the nominal effective inertia of every channel is taken (:func:`channel_inertia`).

    ``poses`` are joint angles (P, n), rad; the base is level at the origin. The inertia of
    a channel is the ``statistic`` of its mass-matrix diagonal entry over the P poses (for
    one pose, that pose's entry). ``paper_poses`` (P', 2) are the paper arm's poses under
    the same rule: the reference that the shipped gains are scaled from.
    """

    poses: np.ndarray  # (P, n) joint angles, rad
    statistic: str  # one of INERTIA_STATISTICS (any of them for P = 1)
    paper_poses: np.ndarray  # (P', 2) joint angles of the paper's arm, rad
    description: str  # one line for people, e.g. "median over scenario 2's joint range (200 poses)"


def zero_pose_rule(n_joints: int) -> InertiaRule:
    """The arm at q = 0, scaled from the paper's arm at q = 0 (:func:`default_gains`' rule)."""
    return InertiaRule(np.zeros((1, n_joints)), "median", np.zeros((1, PAPER_JOINTS)), "the zero pose q = 0")


def pose_rule(pose) -> InertiaRule:
    """The arm at one pose (joint angles, rad), scaled from the paper's arm at q = 0.

    Raises:
        ValueError: a pose that is not a finite 1-D list of numbers.
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.ndim != 1 or not np.all(np.isfinite(pose)):
        raise ValueError(f"a pose is a list of finite joint angles in rad, got {pose.tolist()}")
    text = ", ".join(f"{v:g}" for v in pose)
    return InertiaRule(pose[None, :], "median", np.zeros((1, PAPER_JOINTS)), f"the pose q = [{text}] rad")


def joint_range_poses(reference, n_joints: int, duration: float, samples: int = RANGE_SAMPLES) -> np.ndarray:
    """The joint reference q_d(t) at ``samples`` times evenly over [0, duration], (P, n) rad.

    ``reference`` is a scenario's reference (4 + n channels, joints last; a
    :class:`~rise_jax.scenarios.references.Sinusoids` or :class:`~rise_jax.scenarios.references.Reference`).
    A reference whose joints do not move gives its one pose (P = 1).
    """
    times = jnp.linspace(0.0, duration, samples)
    values = np.asarray(jax.vmap(reference)(times), np.float64)[:, 4 : 4 + n_joints]
    if values.shape[1] != n_joints:
        raise ValueError(f"the scenario's reference has {values.shape[1]} joint channels, the arm {n_joints}")
    if np.all(np.ptp(values, axis=0) <= 1e-12 * (1.0 + np.max(np.abs(values), axis=0))):
        return values[:1]
    return values


@functools.lru_cache(maxsize=1)
def _paper_range_poses() -> np.ndarray:
    return joint_range_poses(paper_scenario(2, PAPER_JOINTS).reference, PAPER_JOINTS, PAPER_RANGE_DURATION)


def joint_range_rule(
    reference, n_joints: int, duration: float, statistic: str = DEFAULT_INERTIA_STATISTIC, name: str = "the scenario"
) -> InertiaRule:
    """The ``statistic`` over a scenario's joint range, scaled from the paper's arm under
    the same statistic over scenario 2's joint range (:data:`PAPER_RANGE_DURATION`).

    Poses: :func:`joint_range_poses`. So the paper's arm on scenario 2 gets the shipped
    gains under every statistic. Which statistic (``INERTIA_STATISTICS``):

    * ``median`` (the default): the inertia the channel has for most of the run. The
      control-rate factor of :mod:`rise_jax.analysis.control_rate`, c_j = h x (velocity gain /
      true inertia), holds the force-level gain K_j + rho over the inertia at the
      current pose. With K_j = K_paper,j (M_stat / M_paper,stat), the K share of c at the
      range's lightest pose is h K_paper,j / M_paper,stat x (M_stat / M_min): ``min``
      keeps it at the paper's (never above), ``median`` raises it by M_med / M_min,
      ``max`` by M_max / M_min. The paper's K_f / M is a few 1/s against a control rate
      of 1000/s (h K_f / M ~ 0.003 on its joints), so the median keeps c within
      :data:`~rise_jax.analysis.control_rate.CONTROL_RATE_LIMIT` unless M_med / M_min is in the
      hundreds; on the yaw-first arm of ``tests/test_gains_pose.py`` (M_med / M_min = 52
      on joint 1) joint 1's largest c over 8 uncertainty draws is 0.72, 0.53 at q = 0
      (``pytest -n 0 tests/test_gains_pose.py -k control_rate``). ``min`` gives nothing
      over q = 0 on a range that passes through the pose where the channel is lightest
      (there: the links hanging straight down).
    * ``min``: the conservative choice: no pose of the range sees a larger K / M than
      the paper's arm.
    * ``max``: the stiffest choice; check it with ``rise-jax check-gains``.
    """
    if statistic not in INERTIA_STATISTICS:
        raise ValueError(f"unknown inertia statistic {statistic!r}; choose one of {', '.join(INERTIA_STATISTICS)}")
    poses = joint_range_poses(reference, n_joints, duration)
    if len(poses) == 1:
        text = ", ".join(f"{v:g}" for v in poses[0])
        return InertiaRule(poses, statistic, _paper_range_poses(),
                           f"{name}'s joint reference holds one pose, q = [{text}] rad")  # fmt: skip
    return InertiaRule(poses, statistic, _paper_range_poses(),
                       f"{statistic} over {name}'s joint range ({len(poses)} poses)")  # fmt: skip


@functools.partial(jax.jit, static_argnums=0)
def _pose_mass_diagonals(model, params, joint_poses):
    """diag M(q) at every pose, (P, 6 + n); q = (0 base position, level attitude, joint pose)."""
    dtype = jnp.asarray(params.base_mass).dtype
    joint_poses = jnp.asarray(joint_poses, dtype)
    base = jnp.zeros((joint_poses.shape[0], 6), dtype)
    q = jnp.concatenate([base, joint_poses], axis=1)
    return jax.vmap(lambda qi: jnp.diag(mass_matrix(model, params, qi)))(q)


_STATISTICS = {"median": np.median, "min": np.min, "max": np.max}


def channel_inertia(model, params, poses=None, statistic: str = "median") -> dict[str, np.ndarray]:
    """Nominal effective inertia of every channel: the mass-matrix diagonal at the arm's poses.

    u channels (x, y) and z: the total mass; roll, pitch, yaw and the joints: their
    diagonal entries of M(q), the base level, taken as ``statistic`` over ``poses``.

    Args:
        model, params: the arm and its nominal parameters.
        poses: joint angles (P, n) or one pose (n,), rad; None: q = 0 (the arm at its
            zero pose).
        statistic: ``median``, ``min`` or ``max`` over the poses, per channel.
    Returns:
        ``{"u": (2,), "f": (4 + n,)}``.
    """
    if poses is None:
        diag = np.asarray(zero_pose_mass_diagonal(model, params), np.float64)
    else:
        if statistic not in _STATISTICS:
            raise ValueError(f"unknown inertia statistic {statistic!r}; choose one of {', '.join(INERTIA_STATISTICS)}")
        poses = np.atleast_2d(np.asarray(poses, np.float64))
        if poses.ndim != 2 or poses.shape[1] != model.n_joints or len(poses) == 0:
            raise ValueError(f"poses must have {model.n_joints} joint angles each, got shape {poses.shape}")
        diags = np.asarray(_pose_mass_diagonals(model, params, poses), np.float64)
        diag = _STATISTICS[statistic](diags, axis=0)
    return {"u": diag[0:2], "f": np.concatenate([diag[2:6], diag[6:]])}


@functools.lru_cache(maxsize=1)
def _paper_inertia() -> dict[str, np.ndarray]:
    return channel_inertia(*paper_model())


def _rule_inertias(model, params, rule: InertiaRule | None):
    """(the model's channel inertias, the paper's) under ``rule`` (None: both at q = 0)."""
    if rule is None:
        return channel_inertia(model, params), _paper_inertia()
    if rule.poses.ndim != 2 or rule.poses.shape[1] != model.n_joints:
        raise ValueError(f"an inertia rule for {rule.poses.shape[-1]} joint(s), but the arm has {model.n_joints}")
    mine = channel_inertia(model, params, rule.poses, rule.statistic)
    return mine, channel_inertia(*paper_model(), poses=rule.paper_poses, statistic=rule.statistic)


def gains_for_model(controller: str, model, params, rule: InertiaRule | None = None) -> dict:
    """Gains for any arm from the shipped ones, by one documented rule.

    Channel c of the model takes the shipped entry of the paper's channel c (joint j > 2
    takes the paper's last joint); bandwidth gains are copied, and the input-level gains
    (:data:`INPUT_LEVEL_GAINS`) are multiplied by the ratio of the channel's nominal
    effective inertia (:func:`channel_inertia`) to the paper channel's, both under
    ``rule`` (:class:`InertiaRule`; None: both arms at q = 0). For the paper's own model
    every ratio is 1 under the zero-pose rule and under every statistic over scenario 2's
    joint range, so the result is the shipped file.
    """
    shipped = _shipped(controller)
    mine, paper = _rule_inertias(model, params, rule)
    n = model.n_joints
    source = np.array([0, 1, 2, 3] + [4 + min(j, PAPER_JOINTS - 1) for j in range(n)])
    out = {}
    for gain in gain_spec(controller).gains:
        value = shipped[gain.name]
        if gain.group == "f":
            value = value[source]
        if gain.input_level:  # never a scalar (GainSpec checks)
            reference = paper[gain.group] if gain.group == "u" else paper["f"][source]
            value = value * (mine[gain.group] / reference)
        out[gain.name] = np.asarray(value, np.float64)
    gains = validate_gains(controller, out, n, source=f"gains for {model.name or 'the model'}")
    return {k: jnp.asarray(v) for k, v in gains.items()}


def default_gains(
    controller: str, model=PAPER_JOINTS, params=None, warn: bool = False, rule: InertiaRule | None = None
) -> dict:
    """The controller's default gains for a model.

    Args:
        controller: one of :data:`CONTROLLERS`.
        model: an ArmModel (with ``params``, its nominal PhysicalParams): gains for that
            arm by :func:`gains_for_model`; or the number of joints, which must be the
            paper's 2 (the shipped files, RISE: Table I).
        params: the model's nominal parameters (needed with an ArmModel).
        warn: warn when Theorem 2's condition fails.
        rule: with an ArmModel, where its effective inertias are taken
            (:class:`InertiaRule`, e.g. :func:`joint_range_rule`); None: q = 0.
    Raises:
        GainsError: an unknown controller, or a joint count the shipped files do not fit.
    """
    if isinstance(model, bool) or (isinstance(model, int) and model < 0):
        raise GainsError(f"n_joints must be a non-negative integer, got {model!r}")
    if isinstance(model, int):
        if model != PAPER_JOINTS:
            raise GainsError(
                f"the shipped {controller} gains are for the paper's {PAPER_JOINTS}-joint arm, not {model} joints; "
                f"use default_gains({controller!r}, model, params) or `rise-jax gains --controller {controller} "
                "--model FILE --out gains.json`"
            )
        gains = {k: jnp.asarray(v) for k, v in _shipped(controller).items()}
        n_joints = PAPER_JOINTS
    else:
        if params is None:
            raise GainsError("default_gains(controller, model, params): give the model's nominal parameters")
        gains = gains_for_model(controller, model, params, rule)
        n_joints = model.n_joints
    if warn:
        warn_theorem2(controller, gains, n_joints)
    return gains
