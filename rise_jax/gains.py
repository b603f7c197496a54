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

import jax.numpy as jnp
import numpy as np

from rise_jax.controllers import CONTROLLERS, gain_spec
from rise_jax.controllers.spec import channel_names
from rise_jax.dynamics import zero_pose_mass_diagonal
from rise_jax.model import paper_model
from rise_jax.output_files import write_text

# Derived from the controller modules' GAIN_SPECs (rise_jax.controllers.spec).
GAIN_SPECS: dict[str, dict[str, str]] = {name: gain_spec(name).groups for name in CONTROLLERS}
DEFAULT_FILES = {name: gain_spec(name).default_file for name in CONTROLLERS}
PAPER_JOINTS = 2  # the shipped files are written for the paper's 2-joint arm


class GainsError(ValueError):
    """A gains file or dict that cannot be used; the message says what and how to fix it."""


def validate_gains(controller: str, raw: dict, n_joints: int, source: str = "<gains>") -> dict:
    """Check names, lengths and positivity; return a dict of float64 numpy arrays."""
    if not isinstance(controller, str) or controller not in GAIN_SPECS:
        raise GainsError(f"{source}: unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    spec = gain_spec(controller)
    missing = [k for k in spec.names if k not in raw]
    if missing:
        raise GainsError(f"{source}: {controller} gains missing entries: {', '.join(missing)}")
    unknown = [k for k in raw if k not in spec.names and k != "controller"]
    if unknown:
        raise GainsError(f"{source}: unknown entries for {controller}: {', '.join(unknown)}")
    gains = {}
    for gain in spec.gains:
        name = gain.name
        if not _numeric(raw[name]):
            raise GainsError(f"{source}: entry {name} must be numbers, got {raw[name]!r}")
        try:
            value = np.asarray(raw[name], dtype=np.float64)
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
    """Read a gains file -> (controller, gains as jnp arrays). Raises GainsError."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as exc:
        raise GainsError(f"{path}: cannot read gains file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise GainsError(f"{path}: not a UTF-8 text file") from None
    except json.JSONDecodeError as exc:
        raise GainsError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(raw, dict):
        raise GainsError(f"{path}: a gains file is a JSON object of named entries")
    file_controller = raw.get("controller", controller)
    if file_controller is None:
        raise GainsError(f"{path}: missing entry 'controller' (one of {', '.join(CONTROLLERS)})")
    if controller is not None and file_controller != controller:
        raise GainsError(f"{path}: gains are for {file_controller!r}, but controller {controller!r} was asked for")
    gains = validate_gains(file_controller, raw, n_joints, source=str(path))
    if warn:
        warn_theorem2(file_controller, gains, n_joints)
    return file_controller, {k: jnp.asarray(v) for k, v in gains.items()}


def gains_to_json(controller: str, gains: dict) -> str:
    """The text of a gains file (the format :func:`load_gains` reads)."""
    if controller not in GAIN_SPECS:
        raise GainsError(f"unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    doc = {"controller": controller}
    for name in gain_spec(controller).names:
        value = np.asarray(gains[name], dtype=np.float64)
        doc[name] = float(value) if value.ndim == 0 else [float(v) for v in value]
    return json.dumps(doc, indent=2) + "\n"


def save_gains(path, controller: str, gains: dict) -> None:
    """Write gains in the format :func:`load_gains` reads (atomically: never half a file)."""
    write_text(path, gains_to_json(controller, gains))


# Gains whose entries are forces or torques (they scale with the channel's inertia); the
# others are bandwidths or filter constants (1/s, 1/s^2, s), independent of the inertia.
INPUT_LEVEL_GAINS = {name: gain_spec(name).input_level_gains for name in CONTROLLERS}


def _shipped(controller: str) -> dict:
    if controller not in DEFAULT_FILES:
        raise GainsError(f"unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    text = (resources.files("rise_jax.data") / "gains" / DEFAULT_FILES[controller]).read_text()
    return validate_gains(controller, json.loads(text), PAPER_JOINTS, source=DEFAULT_FILES[controller])


def channel_inertia(model, params) -> dict[str, np.ndarray]:
    """Nominal effective inertia of every channel: the mass-matrix diagonal at q = 0.

    u channels (x, y) and z: the total mass; roll, pitch, yaw and the joints: their
    diagonal entries of M(q = 0) (the arm at its zero pose).
    """
    diag = np.asarray(zero_pose_mass_diagonal(model, params), np.float64)
    return {"u": diag[0:2], "f": np.concatenate([diag[2:6], diag[6:]])}


@functools.lru_cache(maxsize=1)
def _paper_inertia() -> dict[str, np.ndarray]:
    return channel_inertia(*paper_model())


def gains_for_model(controller: str, model, params) -> dict:
    """Gains for any arm from the shipped ones, by one documented rule.

    Channel c of the model takes the shipped entry of the paper's channel c (joint j > 2
    takes the paper's last joint); bandwidth gains are copied, and the input-level gains
    (:data:`INPUT_LEVEL_GAINS`) are multiplied by the ratio of the channel's nominal
    effective inertia (:func:`channel_inertia`) to the paper channel's. For the paper's
    own model every ratio is 1, so the result is the shipped file.
    """
    shipped = _shipped(controller)
    paper = _paper_inertia()
    mine = channel_inertia(model, params)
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


def default_gains(controller: str, model=PAPER_JOINTS, params=None, warn: bool = False) -> dict:
    """The controller's default gains for a model.

    Args:
        controller: one of :data:`CONTROLLERS`.
        model: an ArmModel (with ``params``, its nominal PhysicalParams): gains for that
            arm by :func:`gains_for_model`; or the number of joints, which must be the
            paper's 2 (the shipped files, RISE: Table I).
        params: the model's nominal parameters (needed with an ArmModel).
        warn: warn when Theorem 2's condition fails.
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
        gains = gains_for_model(controller, model, params)
        n_joints = model.n_joints
    if warn:
        warn_theorem2(controller, gains, n_joints)
    return gains
