"""Model files: parse, validate, and split into static structure and physical parameters.

A model file is a small URDF-like TOML document (format in docs/model.md, "Model files"),
or a URDF file (``.urdf``, translated to the same document by :mod:`rise_jax.robot.urdf`).
Loading it gives two objects:

* :class:`ArmModel` -- the static structure (number of joints, joint placements and
  axes, gravity). It is hashable by identity and closed over by jitted functions.
* :class:`PhysicalParams` -- a pytree of arrays (masses, inertias, link CoM offsets),
  the quantities that are uncertain, batched by ``vmap`` and differentiated.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.files.textfiles import finite_number as _number
from rise_jax.files.textfiles import read_toml
from rise_jax.physics.dynamics import zero_pose_mass_diagonal
from rise_jax.robot.field_bounds import ANGLE as _ANGLE
from rise_jax.robot.field_bounds import AXIS as _AXIS
from rise_jax.robot.field_bounds import LENGTH as _LENGTH
from rise_jax.robot.field_bounds import MAX_GRAVITY, MAX_INERTIA, MAX_MASS
from rise_jax.robot.inertia import check_inertia
from rise_jax.robot.rotors import parse_rotors
from rise_jax.robot.urdf import model_document as urdf_model_document

PAPER_MODEL_FILE = "paper_arm.toml"


class PhysicalParams(NamedTuple):
    """Inertial parameters of the aerial manipulator (n = number of joints)."""

    base_mass: jnp.ndarray  # () kg, m_0
    base_inertia: jnp.ndarray  # (3, 3) kg m^2, about the base CoM, base frame
    link_mass: jnp.ndarray  # (n,) kg, m_1..m_n
    link_inertia: jnp.ndarray  # (n, 3, 3) kg m^2, about each link CoM, link frame
    link_com: jnp.ndarray  # (n, 3) m, link CoM in its link (joint) frame

    @property
    def total_mass(self):
        """m_L of Proposition 1, kg."""
        return self.base_mass + jnp.sum(self.link_mass)

    def astype(self, dtype) -> "PhysicalParams":
        return PhysicalParams(*(jnp.asarray(x, dtype=dtype) for x in self))


@dataclass(frozen=True, eq=False)
class ArmModel:
    """Static structure of a multirotor with a serial arm of revolute joints.

    Compared and hashed by identity, so it can be a static argument / closure of jit.
    Arrays are numpy (constants folded into the compiled program).
    """

    name: str
    gravity: float  # m/s^2, along -z of the world
    origin_xyz: np.ndarray  # (n, 3) m, joint position in the parent frame
    origin_rotation: np.ndarray  # (n, 3, 3), fixed rotation RPY(origin_rpy)
    axis: np.ndarray  # (n, 3), unit joint axis in the joint frame
    origin_rpy: np.ndarray  # (n, 3) rad, as written in the file (for MJCF export)
    # Actuator limits (used when a rollout saturates its inputs; see README "Model files").
    input_lower: np.ndarray = None  # (4 + n,) [T_min N; tau_min N m (3); joint tau_min N m (n)]
    input_upper: np.ndarray = None  # (4 + n,)
    # The tool point (end effector): a point fixed in one link frame ([tool] of a model file).
    tool_link: int = None  # 1..n: link (joint) index; 0: the base (CoM frame); None: the last link
    tool_offset: np.ndarray = None  # (3,) m, in that link's frame; None: its origin
    # The vehicle's rotors ([rotors] of a model file, rise_jax.robot.rotors.Rotors): used by a
    # realism profile with rotors; None: a profile's preset stands in.
    rotors: object = None

    @property
    def n_joints(self) -> int:
        return int(self.origin_xyz.shape[0])

    @property
    def n_dof(self) -> int:
        """Dimension of q = [p; phi; theta]: 6 + n."""
        return 6 + self.n_joints

    @property
    def n_inputs(self) -> int:
        """Dimension of u = [T; tau_phi; tau_theta]: 4 + n."""
        return 4 + self.n_joints


def paper_model() -> tuple[ArmModel, PhysicalParams]:
    """The seed paper's arm (Table I), shipped as ``rise_jax/data/paper_arm.toml``.

    Read once per precision: the model is frozen and its parameters are immutable JAX
    arrays, so every caller can share them (a command asks for it more than once).
    """
    return _paper_model(bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=2)
def _paper_model(x64: bool) -> tuple[ArmModel, PhysicalParams]:
    with resources.as_file(resources.files("rise_jax.data") / PAPER_MODEL_FILE) as path:
        return load_model(path)


def load_model(path) -> tuple[ArmModel, PhysicalParams]:
    """Read and validate a model file: TOML, or URDF by the suffix ``.urdf`` (see :mod:`rise_jax.robot.urdf`).

    Raises one ``ValueError`` naming the file and the joint, link or field.
    """
    if Path(path).suffix.lower() == ".urdf":
        doc, source = urdf_model_document(path, default_joint_torque_max=DEFAULT_JOINT_TORQUE_MAX)
        return parse_model(doc, source=source)
    return parse_model(read_toml(path, "model"), source=str(path))


_TOP_KEYS = {"gravity", "base", "joints", "name", "limits", "tool", "rotors"}
_TOOL_KEYS = {"link", "offset"}
_LIMIT_KEYS = {"thrust_min", "thrust_max", "torque_max", "joint_torque_max"}
# Documented defaults of [limits]: thrust 0..2x hover (nominal total mass), body torque
# +-[4, 4, 1] N m (a ~2.5 kg quadrotor with 0.25 m arms), joint torque +-5 N m.
DEFAULT_THRUST_MAX_HOVER_RATIO = 2.0
DEFAULT_TORQUE_MAX = (4.0, 4.0, 1.0)
DEFAULT_JOINT_TORQUE_MAX = 5.0
_BASE_KEYS = {"mass", "inertia"}
# MAX_MASS, MAX_INERTIA (rise_jax.robot.field_bounds): sanity bounds far beyond any aerial vehicle.
# Bounds on the raw geometry, checked field by field before anything is derived from it, so
# a typo is reported on the field that holds it (not on a mass matrix built from it).
_JOINT_KEYS = {"origin_xyz", "origin_rpy", "axis", "mass", "com", "inertia"}


def parse_model(doc: dict, source: str = "<model>") -> tuple[ArmModel, PhysicalParams]:
    """Validate a parsed model document (the TOML as a dict)."""

    def fail(where, field, msg):
        raise ValueError(f"{source}: {where}: field '{field}': {msg}")

    _reject_unknown(doc, _TOP_KEYS, lambda k: fail("top level", k, "unknown key"))
    gravity = _number(doc.get("gravity", 9.81), lambda m: fail("top level", "gravity", m))
    if not 0 < gravity <= MAX_GRAVITY:
        fail("top level", "gravity", f"must be > 0 and at most {MAX_GRAVITY:g} m/s^2 (magnitude along -z; hover "
             f"needs it), got {gravity:g}")

    base = doc.get("base")
    if not isinstance(base, dict):
        fail("top level", "base", "missing [base] table")
    _reject_unknown(base, _BASE_KEYS, lambda k: fail("base", k, "unknown key"))
    base_mass = _mass(base, lambda f, m: fail("base", f, m))
    base_inertia = _inertia(base, lambda f, m: fail("base", f, m))

    joints = doc.get("joints", [])
    if not isinstance(joints, list):
        fail("top level", "joints", "must be an array of tables [[joints]]")
    xyz, rpy, axes, masses, coms, inertias = [], [], [], [], [], []
    for i, joint in enumerate(joints, start=1):
        where = f"joint {i}"

        def jfail(f, m, where=where):
            fail(where, f, m)

        if not isinstance(joint, dict):
            jfail("joints", "must be a table")
        _reject_unknown(joint, _JOINT_KEYS, lambda k: jfail(k, "unknown key"))
        xyz.append(_vector(joint, "origin_xyz", jfail, default=(0.0, 0.0, 0.0), **_LENGTH))
        rpy.append(_vector(joint, "origin_rpy", jfail, default=(0.0, 0.0, 0.0), **_ANGLE))
        axis = _vector(joint, "axis", jfail, **_AXIS)
        norm = float(np.linalg.norm(axis))
        if norm < 1e-12:
            jfail("axis", "must be a non-zero vector")
        axes.append(axis / norm)
        masses.append(_mass(joint, jfail))
        coms.append(_vector(joint, "com", jfail, default=(0.0, 0.0, 0.0), **_LENGTH))
        inertias.append(_inertia(joint, jfail))

    n = len(joints)
    total = base_mass + sum(masses)
    if total <= 0:
        fail("top level", "mass", "total mass must be positive")
    lower, upper = _limits(doc.get("limits", {}), n, gravity * total, lambda f, m: fail("limits", f, m))
    tool_link, tool_offset = _tool(doc.get("tool", {}), n, lambda f, m: fail("tool", f, m))
    rotors = parse_rotors(doc["rotors"], lambda f, m: fail("rotors", f, m)) if "rotors" in doc else None
    model = ArmModel(
        name=str(doc.get("name", Path(source).stem)),
        gravity=gravity,
        origin_xyz=np.array(xyz, dtype=np.float64).reshape(n, 3),
        origin_rotation=np.array([_rpy_matrix(r) for r in rpy], dtype=np.float64).reshape(n, 3, 3),
        axis=np.array(axes, dtype=np.float64).reshape(n, 3),
        origin_rpy=np.array(rpy, dtype=np.float64).reshape(n, 3),
        input_lower=lower,
        input_upper=upper,
        tool_link=tool_link,
        tool_offset=tool_offset,
        rotors=rotors,
    )
    params = PhysicalParams(
        base_mass=jnp.asarray(base_mass),
        base_inertia=jnp.asarray(base_inertia),
        link_mass=jnp.asarray(np.array(masses, dtype=np.float64).reshape(n)),
        link_inertia=jnp.asarray(np.array(inertias, dtype=np.float64).reshape(n, 3, 3)),
        link_com=jnp.asarray(np.array(coms, dtype=np.float64).reshape(n, 3)),
    )
    _check_joint_inertia(model, params, fail)
    return model, params


def _check_joint_inertia(model, params, fail):
    """Every joint must move some inertia (else M is singular: a massless tip link, or a
    point mass on its own joint axis). Checked on M's diagonal at q = 0."""
    diag = np.asarray(zero_pose_mass_diagonal(model, params))
    scale = max(float(np.max(np.abs(diag))), 1e-300)
    for j in range(model.n_joints):
        if not diag[6 + j] > 1e-9 * scale:
            fail(f"joint {j + 1}", "inertia", "this joint moves no mass or inertia (the mass matrix would be singular)")


def _limits(table, n, hover_thrust, fail):
    """Input bounds (lower, upper) of u = [T; tau_phi; tau_theta] from the [limits] table."""
    if not isinstance(table, dict):
        fail("limits", "must be a table [limits]")
    _reject_unknown(table, _LIMIT_KEYS, lambda k: fail(k, "unknown key"))
    t_min = _number(table.get("thrust_min", 0.0), lambda m: fail("thrust_min", m))
    t_max = _number(table.get("thrust_max", DEFAULT_THRUST_MAX_HOVER_RATIO * hover_thrust), lambda m: fail("thrust_max", m))
    if t_min < 0 or not t_max > t_min:
        fail("thrust_max", f"need 0 <= thrust_min < thrust_max, got {t_min}, {t_max}")
    if not np.isfinite(t_max):
        fail("thrust_max", f"the default, {DEFAULT_THRUST_MAX_HOVER_RATIO:g} x hover thrust, is not finite; give one")
    scalar = table.get("torque_max")
    if isinstance(scalar, (int, float)) and not isinstance(scalar, bool):
        torque = np.full(3, _number(scalar, lambda m: fail("torque_max", m)))
    else:
        torque = _vector(table, "torque_max", fail, default=DEFAULT_TORQUE_MAX)
    joint = table.get("joint_torque_max", DEFAULT_JOINT_TORQUE_MAX)
    joint = [joint] * n if isinstance(joint, (int, float)) and not isinstance(joint, bool) else joint
    if not isinstance(joint, list) or len(joint) != n:
        fail("joint_torque_max", f"must be a number or a list of {n} numbers, got {joint!r}")
    joint = np.array([_number(v, lambda m: fail("joint_torque_max", m)) for v in joint], dtype=np.float64)
    if np.any(torque <= 0):
        fail("torque_max", f"torque limits must be positive, got {torque.tolist()}")
    if np.any(joint <= 0):
        fail("joint_torque_max", f"torque limits must be positive, got {joint.tolist()}")
    upper = np.concatenate([[t_max], torque, joint])
    lower = np.concatenate([[t_min], -torque, -joint])
    return lower, upper


def _tool(table, n, fail):
    """(link index, offset) of the tool point from the [tool] table: the last link's origin by default."""
    if not isinstance(table, dict):
        fail("tool", "must be a table [tool]")
    _reject_unknown(table, _TOOL_KEYS, lambda k: fail(k, "unknown key"))
    link = table.get("link", n)
    if isinstance(link, bool) or not isinstance(link, int) or not 0 <= link <= n:
        fail("link", f"must be an integer link index 1..{n} (0: the base), got {link!r}")
    return link, _vector(table, "offset", fail, default=(0.0, 0.0, 0.0), **_LENGTH)


def _reject_unknown(table, allowed, on_unknown):
    for key in table:
        if key not in allowed:
            on_unknown(key)


def _vector(table, field, fail, default=None, bound=None, what="") -> np.ndarray:
    """3 finite numbers; with ``bound``, each at most ``bound`` in size (else ``what`` is the message)."""
    if field not in table:
        if default is None:
            fail(field, "missing")
        return np.array(default, dtype=np.float64)
    value = table[field]
    if not isinstance(value, list) or len(value) != 3:
        fail(field, f"must be a list of 3 numbers, got {value!r}")
    vector = np.array([_number(v, lambda m: fail(field, m)) for v in value], dtype=np.float64)
    if bound is not None and np.max(np.abs(vector)) > bound:
        fail(field, f"{what}, got {[float(f'{v:.6g}') for v in vector]}")
    return vector


def _mass(table, fail) -> float:
    if "mass" not in table:
        fail("mass", "missing")
    mass = _number(table["mass"], lambda m: fail("mass", m))
    if not 0 <= mass <= MAX_MASS:
        fail("mass", f"must be in [0, {MAX_MASS:g}] kg, got {mass}")
    return mass


def _inertia(table, fail) -> np.ndarray:
    """3 numbers (principal moments) or a 3x3 matrix; symmetric PSD, triangle inequality."""
    if "inertia" not in table:
        fail("inertia", "missing")
    value = table["inertia"]
    if isinstance(value, list) and len(value) == 3 and all(not isinstance(v, list) for v in value):
        diag = [_number(v, lambda m: fail("inertia", m)) for v in value]
        inertia = np.diag(diag)
    elif isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) and len(r) == 3 for r in value):
        inertia = np.array([[_number(v, lambda m: fail("inertia", m)) for v in row] for row in value])
    else:
        fail("inertia", f"must be 3 numbers (diagonal) or a 3x3 matrix, got {value!r}")
    if np.max(np.abs(inertia)) > MAX_INERTIA:
        fail("inertia", f"entries must be at most {MAX_INERTIA:g} kg m^2 in size")
    check_inertia(inertia, lambda m: fail("inertia", m))
    return inertia


def _rpy_matrix(rpy) -> np.ndarray:
    """URDF's RPY rotation, fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll), (3, 3).

    The same as scipy's ``Rotation.from_euler("xyz", rpy).as_matrix()`` to 1e-15, but
    written from the sines and cosines: scipy goes through a quaternion, which rounds a
    right angle's cos to 2.2e-16 instead of cos(pi/2) = 6.1e-17 (the paper arm's joint 1),
    and the exact-sign closed loop at the nominal plant amplifies such a change into
    percent-level differences of its chattering-floor metrics.
    """
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx
