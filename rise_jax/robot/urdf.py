"""URDF import: a robot description as a rise_jax model document.

``rise_jax.load_model("robot.urdf")`` reads the file with yourdfpy (meshes are never
loaded, so missing mesh files do not matter), turns it into the document that a model
TOML file parses to, and validates that with :func:`rise_jax.robot.model.parse_model`. The
mapping:

* **Base.** The root link is the multirotor. Together with every link joined to it by
  fixed joints it forms the base body. The base frame of rise_jax is the base CoM frame, so
  its origin is that body's CoM. Its axes are those of the root link frame, because thrust
  and body torques act along the airframe's axes; a rotated <inertial> origin only turns the
  inertia tensor into them (R I R^T). The first joint's origin is re-expressed in this frame
  (its xyz minus the base CoM, given in the root link frame).
* **Joints.** After fixed joints are merged, the ``revolute`` and ``continuous`` joints must
  form one serial chain from the root: joint i has the origin and axis of the URDF joint, and
  link frame i is the URDF frame of its child link. Joint position limits, velocity limits
  and <dynamics> have no counterpart in the model and are ignored; ``prismatic``,
  ``floating``, ``planar`` and <mimic> joints are rejected.
* **Links.** Link i's mass, CoM (in its link frame) and full inertia (about the CoM, link
  frame axes) are those of its child link's <inertial> merged with every link fixed to it.
* **Fixed joints** merge the child into the parent body: masses add, the CoM is the
  weighted mean, and inertias are rotated into the parent frame and moved to the common CoM
  by the parallel-axis theorem (:mod:`rise_jax.robot.inertia`). Fixed subtrees may branch (a
  camera and a tool frame on one wrist); only the moving joints must form a chain.
* **Massless links.** A link without <inertial> is a massless frame (a tool or sensor
  frame). Each body, the base and every moving link, needs at least one <inertial> among the
  links it is made of; otherwise the file is rejected naming the link.
* **Limits.** A joint's torque limit is its ``<limit effort=...>`` where that is > 0, else the
  model-file default. Thrust and body-torque limits and gravity come from an optional
  companion TOML next to the URDF, ``robot.limits.toml`` for ``robot.urdf``, with the keys of
  a model file: ``gravity`` and a ``[limits]`` table (thrust_min, thrust_max, torque_max,
  joint_torque_max); absent keys take the model-file defaults (gravity 9.81 m/s^2). A
  ``joint_torque_max`` there replaces the URDF efforts.
* **Rotors.** The companion may have a model file's ``[rotors]`` table
  (:mod:`rise_jax.robot.rotors`); explicit rotor positions there are in the root link's
  frame and are moved to the base CoM frame.
* **Tool point.** The companion's ``[tool]`` table names it: ``link = "name"`` (any link,
  also one merged into its parent) and ``offset = [x, y, z]`` (m, in that link's frame,
  default 0). Without it, the tool point is the origin of the one link named ``tool``,
  ``tool0``, ``tcp``, ``ee``, ``ee_link``, ``end_effector`` or ``end_effector_link`` (any
  case), usually a massless frame on a fixed joint; without such a link, the origin of the
  last moving link's frame (of the root link for a bare multirotor). It is stored as a link
  index and an offset in that link's frame (link 0: the base CoM frame), as in a model
  file's ``[tool]`` table.

Every problem is one ``ValueError`` naming the file and the link or joint; those that
``parse_model`` finds in the translated document (a joint that moves no mass, a bad
``[limits]`` value) name the joint by its index along the chain, as for model files.
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np

from rise_jax.files.textfiles import finite_number, read_toml
from rise_jax.robot.field_bounds import ANGLE, AXIS, LENGTH, MAX_INERTIA, MAX_MASS
from rise_jax.robot.inertia import RigidBody, check_inertia, combine, transformed

COMPANION_SUFFIX = ".limits.toml"
TOOL_LINK_NAMES = ("tool", "tool0", "tcp", "ee", "ee_link", "end_effector", "end_effector_link")
_MOVING = ("revolute", "continuous")
_COMPANION_KEYS = {"gravity", "limits", "tool", "rotors"}
_TOOL_KEYS = {"link", "offset"}
_INERTIA_ATTRIBUTES = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def companion_path(path) -> Path:
    """The companion TOML of a URDF file: ``robot.limits.toml`` next to ``robot.urdf``."""
    path = Path(path)
    return path.with_name(path.stem + COMPANION_SUFFIX)


def model_document(path, default_joint_torque_max: float) -> tuple[dict, str]:
    """The model document (a model TOML file's content as a dict) of a URDF file.

    Args:
        path: the URDF file; its companion TOML is read too when it exists.
        default_joint_torque_max: N m, the model-file default for joints without an effort
            limit (passed in by :mod:`rise_jax.robot.model`, which imports this module).

    Returns:
        ``(document, source)``: the document for ``parse_model`` and the name its errors
        should give (the URDF file, and the companion when there is one).
    """
    path = Path(path)

    def fail(msg):
        raise ValueError(f"{path}: {msg}")

    robot = _read(path, fail)
    links = {}
    for link in robot.links:
        if link.name in links:
            fail(f"link '{link.name}' is defined twice")
        links[link.name] = link
    if not links:
        fail("no <link> elements: a URDF model needs at least its root link (the multirotor)")
    children, parent_joint = _tree(robot, links, fail)
    chain = _chain(_root(links, parent_joint, fail), children, fail)
    # Every link's body (0: the base, i: moving link i) and its frame in that body's head frame.
    where = {name: (index, transform) for index, (_, _, members) in enumerate(chain) for name, transform in members}

    bodies = [_body(links, joint, head, members, fail) for joint, head, members in chain]
    base_com = bodies[0].com
    joints, efforts = [], []
    for index, (joint, _, _) in enumerate(chain[1:], start=1):
        # Joint origin in the parent body's frame: through the fixed joints up to its parent link.
        parent_index, to_parent = where[joint.parent]
        origin = to_parent @ _origin(joint.origin)
        if parent_index == 0:
            origin[:3, 3] -= base_com
        body = bodies[index]
        joints.append(
            {
                "origin_xyz": origin[:3, 3].tolist(),
                "origin_rpy": rpy_from_matrix(origin[:3, :3]).tolist(),
                "axis": _axis(joint, fail).tolist(),
                "mass": body.mass,
                "com": body.com.tolist(),
                "inertia": body.inertia.tolist(),
            }
        )
        efforts.append(_effort(joint, fail))

    document = {
        "name": robot.name,
        "base": {"mass": bodies[0].mass, "inertia": bodies[0].inertia.tolist()},
        "joints": joints,
    }
    companion = companion_path(path)
    extra = _read_companion(companion) if companion.is_file() else {}
    if "gravity" in extra:
        document["gravity"] = extra["gravity"]
    limits = extra.get("limits", {})
    if isinstance(limits, dict) and "joint_torque_max" not in limits:  # else parse_model rejects it
        limits = {**limits, "joint_torque_max": [e if e > 0 else float(default_joint_torque_max) for e in efforts]}
    document["limits"] = limits

    if "rotors" in extra:
        document["rotors"] = _rotors_about_com(extra["rotors"], base_com)
    tool = extra.get("tool")
    if tool:
        tool_link, tool_offset = tool["link"], tool["offset"]
    else:
        tool_link, tool_offset = _default_tool(links, chain, fail), np.zeros(3)
    if tool_link not in where:
        raise ValueError(f"{companion}: tool: field 'link': no link '{tool_link}' in {path.name}")
    index, to_link = where[tool_link]
    offset = to_link[:3, :3] @ tool_offset + to_link[:3, 3]
    document["tool"] = {"link": index, "offset": (offset - base_com if index == 0 else offset).tolist()}
    source = f"{path} (with {companion.name})" if companion.is_file() else str(path)
    return document, source


def _rotors_about_com(table, base_com):
    """The companion's [rotors] with explicit rotor positions moved from the root link's
    frame to the base CoM frame of a model file (``parse_model`` checks the rest)."""
    if not isinstance(table, dict) or not isinstance(table.get("rotor"), list):
        return table
    moved = []
    for entry in table["rotor"]:
        position = entry.get("position") if isinstance(entry, dict) else None
        if isinstance(position, list) and len(position) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in position
        ):
            entry = {**entry, "position": (np.asarray(position, np.float64) - base_com).tolist()}
        moved.append(entry)
    return {**table, "rotor": moved}


def rpy_from_matrix(rotation) -> np.ndarray:
    """URDF roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll), accurate to rounding everywhere.

    Roll from the last row; yaw and pitch from R Rx(roll)^T = Rz(yaw) Ry(pitch), whose second
    column and last row hold them unscaled, so the angles reproduce R to rounding even at
    pitch = +-pi/2 (the paper arm's first joint), where roll is set to 0.
    """
    r = np.asarray(rotation, np.float64)
    roll = np.arctan2(r[2, 1], r[2, 2])
    c, s = np.cos(roll), np.sin(roll)
    m = r @ np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    yaw = np.arctan2(-m[0, 1], m[1, 1])
    pitch = np.arctan2(-m[2, 0], m[2, 2])
    return np.array([roll, pitch, yaw]) + 0.0  # + 0.0: no negative zeros


def _read(path, fail):
    """The yourdfpy Robot of a file, after the checks that yourdfpy's parser leaves out."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        fail(f"cannot read URDF file ({exc.strerror or exc})")
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as exc:
        fail(f"not valid XML ({exc})")
    if root.tag != "robot":
        fail(f"not a URDF file (root element <{root.tag}>, expected <robot>)")
    _check_elements(root, fail)
    # yourdfpy pulls in trimesh (~0.7 s to import): only URDF loads pay for it, not every
    # model-file load and command start.
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(data),
            build_scene_graph=False,
            build_collision_scene_graph=False,
            load_meshes=False,
            load_collision_meshes=False,
        )
    except Exception as exc:  # yourdfpy raises whatever its parsing meets (ValueError, KeyError, ...)
        fail(f"not a valid URDF ({' '.join(str(exc).split()) or type(exc).__name__})")
    return urdf.robot


def _check_elements(root, fail):
    """What yourdfpy would silently default: names, joint ends, mass values and the six
    inertia entries (a missing ixx would become 1 kg m^2)."""
    if not root.get("name"):
        fail("<robot> has no name attribute")
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            fail("a <link> has no name attribute")
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass, inertia = inertial.find("mass"), inertial.find("inertia")
        if mass is None or mass.get("value") is None:
            fail(f"link '{name}': <inertial> has no <mass value=...>")
        if inertia is None:
            fail(f"link '{name}': <inertial> has no <inertia>")
        missing = [a for a in _INERTIA_ATTRIBUTES if inertia.get(a) is None]
        if missing:
            fail(f"link '{name}': <inertia> lacks {', '.join(missing)} (URDF requires all six entries)")
        _check_origin(inertial.find("origin"), f"link '{name}': <inertial> ", fail)
    for joint in root.findall("joint"):
        name = joint.get("name")
        if not name:
            fail("a <joint> has no name attribute")
        for end in ("parent", "child"):
            element = joint.find(end)
            if element is None or not element.get("link"):
                fail(f"joint '{name}': no <{end} link=...>")
        _check_origin(joint.find("origin"), f"joint '{name}': ", fail)
        axis = f"joint '{name}': <axis xyz=...> must be 3 finite numbers, not all zero"
        _check_numbers(joint.find("axis"), "xyz", f"joint '{name}': <axis xyz>", "axis", fail, axis)


def _check_origin(origin, where, fail):
    """The raw <origin xyz rpy> numbers, each finite and within its own bound (rise_jax.robot.model's)."""
    _check_numbers(origin, "xyz", f"{where}<origin xyz>", "length", fail, f"{where}<origin> must be finite")
    _check_numbers(origin, "rpy", f"{where}<origin rpy>", "angle", fail, f"{where}<origin> must be finite")


def _check_numbers(element, attribute, where, kind, fail, not_finite):
    """Finite numbers (else the message ``not_finite``) within the model file's bound for
    ``kind``, before the parser computes anything from them; other problems are left to the
    later checks."""
    text = None if element is None else element.get(attribute)
    if text is None:
        return
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        return  # not numbers: the parser's message says so
    if len(values) != 3:
        return  # the later checks name these
    if not all(np.isfinite(values)):  # a 400-digit number reads as inf
        fail(f"{not_finite}, got {attribute} = {values}")
    bound = {"length": LENGTH, "angle": ANGLE, "axis": AXIS}[kind]
    if max(abs(v) for v in values) > bound["bound"]:
        fail(f"{where}: {bound['what']}, got {[float(f'{v:.6g}') for v in values]}")


def _tree(robot, links, fail):
    """Child joints of every link and the parent joint of every child link, checked."""
    children = {name: [] for name in links}
    parent_joint = {}
    names = set()
    for joint in robot.joints:
        if joint.name in names:
            fail(f"joint '{joint.name}' is defined twice")
        names.add(joint.name)
        if joint.type not in (*_MOVING, "fixed"):
            fail(
                f"joint '{joint.name}': type '{joint.type}' is not supported "
                "(rise_jax models revolute and continuous joints and merges fixed ones)"
            )
        if joint.mimic is not None and joint.type != "fixed":
            fail(f"joint '{joint.name}': <mimic> joints are not supported")
        if not np.all(np.isfinite(_origin(joint.origin))):
            fail(f"joint '{joint.name}': <origin> must be finite")
        for end in (joint.parent, joint.child):
            if end not in links:
                fail(f"joint '{joint.name}': no link named '{end}'")
        if joint.child in parent_joint:
            first = parent_joint[joint.child].name
            fail(f"link '{joint.child}' is the child of two joints ('{first}', '{joint.name}')")
        parent_joint[joint.child] = joint
        children[joint.parent].append(joint)
    return children, parent_joint


def _root(links, parent_joint, fail):
    roots = [name for name in links if name not in parent_joint]
    if not roots:
        fail("no root link (every link is the child of a joint: the joints form a loop)")
    if len(roots) > 1:
        fail(f"several root links ({', '.join(repr(r) for r in roots)}): the links must form one tree")
    # One root and one parent per link: a link not below the root sits on a loop.
    for name in links:
        seen, link = set(), name
        while link in parent_joint:
            if link in seen:
                fail(f"link '{name}' is not connected to the root link '{roots[0]}' (the joints form a loop)")
            seen.add(link)
            link = parent_joint[link].parent
    return roots[0]


def _chain(root, children, fail):
    """The bodies from the root outwards: (joint moving the body or None, head link,
    [(member link, its frame in the head frame)]), each body a moving link (the root first)
    with the links fixed to it."""
    chain = []
    joint, head = None, root
    while True:
        members, moving = _fixed_group(head, children)
        chain.append((joint, head, members))
        if len(moving) > 1:
            names = ", ".join(f"'{j.name}' (on link '{j.parent}')" for j, _ in moving)
            fail(
                f"link '{head}': {len(moving)} moving joints leave it or the links fixed to it ({names}); "
                "rise_jax models one serial chain"
            )
        if not moving:
            return chain
        joint, _ = moving[0]
        head = joint.child


def _fixed_group(head, children):
    """The links fixed to ``head`` (with their frames in head's frame) and the moving joints
    leaving them (with their parent link's frame)."""
    members, moving = [], []
    stack = [(head, np.eye(4))]
    while stack:
        link, transform = stack.pop()
        members.append((link, transform))
        for joint in children[link]:
            if joint.type == "fixed":
                stack.append((joint.child, transform @ _origin(joint.origin)))
            else:
                moving.append((joint, transform))
    return members, moving


def _body(links, joint, head, members, fail):
    """The mass properties of one body (a moving link and the links fixed to it), head frame."""
    parts = []
    for name, to_link in members:
        inertial = links[name].inertial
        if inertial is None:
            continue
        mass = finite_number(inertial.mass, lambda m, name=name: fail(f"link '{name}': <mass>: {m}"))
        if not 0 <= mass <= MAX_MASS:
            fail(f"link '{name}': <mass> must be >= 0 kg and at most {MAX_MASS:g} kg, got {mass}")
        inertia = np.asarray(inertial.inertia, np.float64)
        if not np.all(np.isfinite(inertia)):
            fail(f"link '{name}': <inertia> entries must be finite")
        if np.max(np.abs(inertia)) > MAX_INERTIA:
            fail(f"link '{name}': <inertia> entries must be at most {MAX_INERTIA:g} kg m^2 in size")
        check_inertia(inertia, lambda m, name=name: fail(f"link '{name}': <inertia>: {m}"))
        origin = _origin(inertial.origin)
        if not np.all(np.isfinite(origin)):
            fail(f"link '{name}': <inertial> <origin> must be finite")
        in_link = transformed(RigidBody(mass, np.zeros(3), inertia), origin[:3, :3], origin[:3, 3])
        parts.append(transformed(in_link, to_link[:3, :3], to_link[:3, 3]))
    if not parts:
        role = "the base needs a mass" if joint is None else f"joint '{joint.name}' would move a massless body"
        fail(f"link '{head}' has no <inertial>, nor has any link fixed to it: {role}")
    return combine(parts)


def _origin(origin) -> np.ndarray:
    return np.eye(4) if origin is None else np.asarray(origin, np.float64)


def _axis(joint, fail) -> np.ndarray:
    axis = np.asarray(joint.axis, np.float64).reshape(-1)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-12:
        fail(f"joint '{joint.name}': <axis xyz=...> must be 3 finite numbers, not all zero, got {axis.tolist()}")
    return axis


def _effort(joint, fail) -> float:
    """The joint's <limit effort>, N m; 0 where the file gives none."""
    if joint.limit is None or joint.limit.effort is None:
        return 0.0
    effort = joint.limit.effort
    if not np.isfinite(effort) or effort < 0:
        fail(f"joint '{joint.name}': <limit effort> must be a finite number >= 0, got {effort}")
    return float(effort)


def _default_tool(links, chain, fail):
    """The tool link when no [tool] table names one (see the module docstring)."""
    named = [name for name in links if name.lower() in TOOL_LINK_NAMES]
    if len(named) > 1:
        names = ", ".join(repr(n) for n in named)
        fail(f"links {names} could each be the tool point: name one in the companion file's [tool] table")
    return named[0] if named else chain[-1][1]


def _read_companion(path) -> dict:
    """gravity, [limits] and [tool] of the companion TOML; the values of gravity and [limits]
    are checked by ``parse_model`` like a model file's."""
    doc = read_toml(path, "URDF companion")

    def fail(where, field, msg):
        raise ValueError(f"{path}: {where}: field '{field}': {msg}")

    for key in doc:
        if key not in _COMPANION_KEYS:
            fail("top level", key, "unknown key (a URDF companion file takes gravity, [limits] and [tool])")
    tool = doc.get("tool")
    if tool is None:
        return doc
    if not isinstance(tool, dict):
        fail("top level", "tool", "must be a table [tool]")
    for key in tool:
        if key not in _TOOL_KEYS:
            fail("tool", key, "unknown key")
    if not isinstance(tool.get("link"), str):
        fail("tool", "link", f"must be the name of a link, got {tool.get('link')!r}")
    offset = tool.get("offset", [0.0, 0.0, 0.0])
    if not isinstance(offset, list) or len(offset) != 3:
        fail("tool", "offset", f"must be a list of 3 numbers (m), got {offset!r}")
    offset = np.array([finite_number(v, lambda m: fail("tool", "offset", m)) for v in offset])
    return {**doc, "tool": {"link": tool["link"], "offset": offset}}
