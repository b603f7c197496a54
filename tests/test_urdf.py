"""URDF import (rise_jax.robot.urdf), checked against MuJoCo's own URDF import.

MuJoCo reads the same files (``MjSpec.from_file``) with fixed joints kept as welded bodies
(``fusestatic`` off), so its merging of fixed links is independent of ours, and a free
joint on the root. Its root body frame is the root link frame, while our base frame sits at
the CoM of the base body (root link plus the links welded to it): the states, forces and
accelerations are moved between the two points here, with the offset c measured in
MuJoCo's model. Joint position limits are switched off there (the model has none).
"""

import dataclasses
import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import rise_jax
from rise_jax.robot import mjcf
from rise_jax.physics.kinematics import euler_zyx_matrix, link_frames, tool_position
from rise_jax.robot.model import parse_model
from rise_jax.robot.urdf import companion_path, rpy_from_matrix

from conftest import DATA

URDFS = ["paper_arm", "arm3_fixed", "fixed_merge"]
SAMPLES = 40
TOL = 1e-8
MODEL_FIELDS = ("origin_xyz", "origin_rotation", "axis", "origin_rpy", "input_lower", "input_upper", "tool_offset")


def assert_same_model(a, b, atol=0.0):
    (model_a, params_a), (model_b, params_b) = a, b
    assert model_a.n_joints == model_b.n_joints
    assert (model_a.name, model_a.gravity, model_a.tool_link) == (model_b.name, model_b.gravity, model_b.tool_link)
    for field in MODEL_FIELDS:
        np.testing.assert_allclose(getattr(model_a, field), getattr(model_b, field), rtol=0, atol=atol, err_msg=field)
    for field, x, y in zip(params_a._fields, params_a, params_b):
        np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=field)


def lifted(params):
    """Zero principal moments lifted as MuJoCo needs (the paper's link 2), as in test_mujoco."""
    return params._replace(
        base_inertia=jnp.asarray(mjcf.lift_zero_moments(np.asarray(params.base_inertia))),
        link_inertia=jnp.asarray(
            np.array([mjcf.lift_zero_moments(i) for i in np.asarray(params.link_inertia)]).reshape(-1, 3, 3)
        ),
    )


class MujocoArm:
    """MuJoCo's model of a URDF file, with the base CoM offset our coordinates need."""

    def __init__(self, path):
        spec = mujoco.MjSpec.from_file(str(path))
        spec.compiler.fusestatic = False
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT | mujoco.mjtDisableBit.mjDSBL_CONTACT
        for body in spec.bodies[1:]:
            i = np.asarray(body.fullinertia, np.float64)
            full = np.array([[i[0], i[3], i[4]], [i[3], i[1], i[5]], [i[4], i[5], i[2]]])
            if body.explicitinertial and np.linalg.eigvalsh(full)[0] < 1e-9:
                lift = mjcf.lift_zero_moments(full)
                body.fullinertia = [lift[0, 0], lift[1, 1], lift[2, 2], lift[0, 1], lift[0, 2], lift[1, 2]]
        spec.worldbody.first_body().add_freejoint()
        self.m = spec.compile()
        self.d = mujoco.MjData(self.m)
        m, d = self.m, self.d
        self.hinge_bodies = m.jnt_bodyid[1:]  # joint 0 is the free joint
        assert np.all(m.jnt_type[1:] == mujoco.mjtJoint.mjJNT_HINGE)
        # The base body: the root and every body welded to it. At qpos0 the root frame is the world.
        mujoco.mj_forward(m, d)
        welded = m.body_weldid == 1
        self.base_mass = float(np.sum(m.body_mass[welded]))
        self.base_com = m.body_mass[welded] @ d.xipos[welded] / self.base_mass  # c, in the root link frame

    def set_state(self, q, qd):
        """Our (q, qd) as MuJoCo's: the free joint sits at the root link origin, p - R c."""
        qpos, qvel = mjcf.to_mujoco_state(q, qd)
        R = np.asarray(euler_zyx_matrix(jnp.asarray(q[3:6])))
        qpos[:3] -= R @ self.base_com
        qvel[:3] -= R @ np.cross(qvel[3:6], self.base_com)
        self.d.qpos[:], self.d.qvel[:] = qpos, qvel
        return R

    def accelerations(self, q, qd, u, delta):
        """Our qdd as MuJoCo computes it, sample by sample; inputs applied the way MuJoCo models
        them: thrust T b3 and body torque at the base CoM (mj_applyFT), hinge torques."""
        m, d = self.m, self.d
        c = self.base_com
        out = np.empty_like(q)
        for k in range(q.shape[0]):
            R = self.set_state(q[k], qd[k])
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            frc = np.zeros(m.nv)
            mujoco.mj_applyFT(m, d, R[:, 2] * u[k, 0], R @ u[k, 1:4], q[k, :3].copy(), 1, frc)
            # Delta in MuJoCo's coordinates about our CoM, then about the root origin: + c x f.
            delta_mj = mjcf.to_mujoco_force(q[k], delta[k])
            delta_mj[3:6] += np.cross(c, R.T @ delta_mj[:3])
            frc += delta_mj
            frc[6:] += u[k, 4:]
            d.qfrc_applied[:] = frc
            mujoco.mj_forward(m, d)
            qacc = d.qacc.copy()
            omega, omega_dot = d.qvel[3:6], qacc[3:6]
            qacc[:3] += R @ (np.cross(omega_dot, c) + np.cross(omega, np.cross(omega, c)))
            out[k] = mjcf.from_mujoco_acceleration(q[k], qd[k], qacc)
        return out


def _fd_batch(model, params, q, qd, u, delta):
    return jax.vmap(lambda *a: rise_jax.forward_dynamics(model, params, *a))(q, qd, u, delta)


fd_batch = jax.jit(_fd_batch, static_argnums=0)
tool_batch = jax.jit(lambda model, params, q: jax.vmap(lambda x: tool_position(model, params, x))(q), static_argnums=0)


def relative_error(ours, ref):
    return float(np.max(np.abs(ours - ref)) / np.max(np.abs(ref)))


def test_paper_urdf_equals_toml(paper):
    assert_same_model(rise_jax.load_model(DATA / "paper_arm.urdf"), paper, atol=1e-15)


def test_fixed_joints_merge_as_by_hand():
    """Battery on the base, camera between two moving joints, tool frame on the camera."""
    merged = rise_jax.load_model(DATA / "fixed_merge.urdf")
    assert_same_model(merged, rise_jax.load_model(DATA / "fixed_merge_by_hand.urdf"), atol=1e-15)
    model, params = merged
    assert float(params.base_mass) == 2.5 and model.tool_link == 1
    np.testing.assert_allclose(model.origin_xyz[0], [0.0, 0.0, -0.03], atol=1e-15)  # base CoM 2 cm below the root


@pytest.mark.parametrize("name", URDFS)
def test_forward_dynamics_match_mujoco_urdf_import(name, sample_states):
    model, params = rise_jax.load_model(DATA / f"{name}.urdf")
    params = lifted(params)
    arm = MujocoArm(DATA / f"{name}.urdf")
    assert arm.m.nv == model.n_dof
    assert np.isclose(arm.base_mass, float(params.base_mass), rtol=1e-14)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(11), SAMPLES)
    ours = np.asarray(fd_batch(model, params, q, qd, u, delta))
    ref = arm.accelerations(q, qd, u, delta)
    assert np.all(np.isfinite(ref)) and np.max(np.abs(ref)) > 1.0
    rel = relative_error(ours, ref)
    assert rel <= TOL, f"max-abs error / max-abs reference = {rel:.3e}"


def test_mujoco_comparison_can_fail(sample_states):
    """1 mm on the camera mount is far outside the tolerance: the check sees merged links."""
    path = DATA / "arm3_fixed.urdf"
    model, params = rise_jax.load_model(path)
    arm = MujocoArm(path)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(11), SAMPLES)
    ref = arm.accelerations(q, qd, u, delta)
    wrong = params._replace(link_com=params.link_com.at[2, 0].add(1e-3 * 0.05 / 0.17))
    assert relative_error(np.asarray(fd_batch(model, wrong, q, qd, u, delta)), ref) > 1e3 * TOL


def _mujoco_tool(arm, q, qd, body, offset):
    out = np.empty((q.shape[0], 3))
    for k in range(q.shape[0]):
        arm.set_state(q[k], qd[k])
        mujoco.mj_kinematics(arm.m, arm.d)
        out[k] = arm.d.xpos[body] + arm.d.xmat[body].reshape(3, 3) @ offset
    return out


@pytest.mark.parametrize("name, tool", [("paper_arm", "forearm"), ("arm3_fixed", "tool"), ("fixed_merge", "tool")])
def test_link_frames_and_tool_point_match_mujoco(name, tool, sample_states):
    """Default tool points (the last link; a link named "tool") and every link frame."""
    model, params = rise_jax.load_model(DATA / f"{name}.urdf")
    arm = MujocoArm(DATA / f"{name}.urdf")
    q, qd, _, _ = sample_states(model, params, np.random.default_rng(12), 20)
    ours = np.asarray(tool_batch(model, params, q))
    np.testing.assert_allclose(ours, _mujoco_tool(arm, q, qd, arm.m.body(tool).id, np.zeros(3)), atol=1e-13)
    for k in range(5):
        arm.set_state(q[k], qd[k])
        mujoco.mj_kinematics(arm.m, arm.d)
        frames = link_frames(model, params, jnp.asarray(q[k]))
        np.testing.assert_allclose(arm.d.xpos[arm.hinge_bodies], frames.joint_origin, atol=1e-13)
        np.testing.assert_allclose(arm.d.xmat[arm.hinge_bodies].reshape(-1, 3, 3), frames.link_rotation, atol=1e-13)


def _with_companion(tmp_path, name, text):
    path = tmp_path / f"{name}.urdf"
    shutil.copy(DATA / f"{name}.urdf", path)
    companion_path(path).write_text(text)
    return path


def test_companion_file_limits_gravity_and_tool(tmp_path, sample_states):
    """The companion sets gravity, [limits] and a tool point on a massless frame two fixed
    joints beyond link 3, with an offset in that frame."""
    offset = np.array([0.01, -0.02, 0.05])
    path = _with_companion(
        tmp_path,
        "arm3_fixed",
        "gravity = 9.80665\n[limits]\nthrust_max = 40.0\ntorque_max = [3.0, 3.0, 0.8]\n"
        f'[tool]\nlink = "camera_optical"\noffset = {offset.tolist()}\n',
    )
    assert path.with_name("arm3_fixed.limits.toml").is_file()
    model, params = rise_jax.load_model(path)
    assert model.gravity == 9.80665 and model.tool_link == 3
    # Joint torque limits from <limit effort>: 4, none (continuous joint: the default 5), 1.5.
    np.testing.assert_array_equal(model.input_upper, [40.0, 3.0, 3.0, 0.8, 4.0, 5.0, 1.5])
    np.testing.assert_array_equal(model.input_lower, [0.0, -3.0, -3.0, -0.8, -4.0, -5.0, -1.5])
    arm = MujocoArm(path)
    q, qd, _, _ = sample_states(model, params, np.random.default_rng(13), 20)
    ref = _mujoco_tool(arm, q, qd, arm.m.body("camera_optical").id, offset)
    np.testing.assert_allclose(np.asarray(tool_batch(model, params, q)), ref, atol=1e-13)

    # A joint_torque_max there replaces the efforts; a tool on the base body is link 0.
    path = _with_companion(tmp_path, "fixed_merge", '[limits]\njoint_torque_max = 2.0\n[tool]\nlink = "battery"\n')
    model, params = rise_jax.load_model(path)
    np.testing.assert_array_equal(model.input_upper[4:], [2.0, 2.0])
    assert model.tool_link == 0
    np.testing.assert_allclose(model.tool_offset, [0.0, 0.0, -0.08], atol=1e-15)  # battery - base CoM
    arm = MujocoArm(path)
    ref = _mujoco_tool(arm, q[:, : model.n_dof], qd[:, : model.n_dof], arm.m.body("battery").id, np.zeros(3))
    np.testing.assert_allclose(np.asarray(tool_batch(model, params, q[:, : model.n_dof])), ref, atol=1e-13)


def test_bare_multirotor_urdf(tmp_path):
    path = tmp_path / "quad.urdf"
    path.write_text(_urdf(links={"l1": None, "l2": None}, joints={"j1": None, "j2": None}))
    model, params = rise_jax.load_model(path)
    assert model.n_joints == 0 and model.tool_link == 0 and float(params.base_mass) == 2.0
    # The root link origin, 0.1 m behind the base CoM along the base x axis.
    np.testing.assert_allclose(model.tool_offset, [-0.1, 0.0, 0.0])
    q = jnp.array([0.1, 0.2, 0.3, 0.2, -0.1, 0.5])
    R = np.asarray(euler_zyx_matrix(q[3:]))
    np.testing.assert_allclose(tool_position(model, params, q), q[:3] - 0.1 * R[:, 0], atol=1e-15)


def test_toml_tool_table(arm3, sample_states):
    """[tool] in a model file: 1-based link index (0: the base), offset in that link's frame."""
    model, params = arm3
    assert model.tool_link == model.n_joints and np.all(model.tool_offset == 0)
    doc = {
        "base": {"mass": 2.0, "inertia": [0.02, 0.02, 0.04]},
        "joints": [
            {"origin_xyz": [0.0, 0.0, -0.1], "origin_rpy": [0.3, 0.0, 0.2], "axis": [0, 1, 0], "mass": 0.4,
             "com": [0.1, 0, 0], "inertia": [0.001, 0.01, 0.01]},
            {"origin_xyz": [0.25, 0.0, 0.0], "axis": [0, 0, 1], "mass": 0.2, "com": [0.05, 0, 0],
             "inertia": [0.0005, 0.002, 0.002]},
        ],
        "tool": {"link": 1, "offset": [0.2, 0.01, -0.03]},
    }
    model, params = parse_model(doc)
    assert model.tool_link == 1
    mj = mujoco.MjModel.from_xml_string(mjcf.to_mjcf(model, params))
    d = mujoco.MjData(mj)
    q, qd, _, _ = sample_states(model, params, np.random.default_rng(14), 10)
    ours = np.asarray(tool_batch(model, params, q))
    for k in range(q.shape[0]):
        d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(q[k], qd[k])
        mujoco.mj_kinematics(mj, d)
        np.testing.assert_allclose(ours[k], d.xpos[2] + d.xmat[2].reshape(3, 3) @ [0.2, 0.01, -0.03], atol=1e-13)
    base = parse_model({**doc, "tool": {"link": 0, "offset": [0.0, 0.0, 0.1]}})
    np.testing.assert_allclose(
        tool_position(*base, jnp.asarray(q[0])), q[0, :3] + np.asarray(euler_zyx_matrix(q[0, 3:6]))[:, 2] * 0.1
    )
    for tool, field in [({"link": 3}, "link"), ({"link": True}, "link"), ({"link": -1}, "link"),
                        ({"link": 1.0}, "link"), ({"offset": [0, 0]}, "offset"), ({"site": 1}, "site"), (3, "tool")]:
        with pytest.raises(ValueError, match=f"<model>: tool: field '{field}'"):
            parse_model({**doc, "tool": tool})


def test_tool_position_default_without_tool_fields(paper):
    """An ArmModel built without the tool fields has its tool point at the last link's origin."""
    model, params = paper
    bare = dataclasses.replace(model, tool_link=None, tool_offset=None)
    q = jnp.array([0.1, 0.2, 0.3, 0.2, -0.1, 0.5, 0.4, -0.7])
    frames = link_frames(model, params, q)
    np.testing.assert_allclose(tool_position(bare, params, q), frames.joint_origin[-1], atol=1e-15)
    np.testing.assert_allclose(jax.jit(tool_position, static_argnums=0)(model, params, q), frames.joint_origin[-1])


def test_rpy_from_matrix_round_trip():
    """Accurate to rounding everywhere, the gimbal-lock pitches +-pi/2 included."""
    rng = np.random.default_rng(15)
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    angles[:40, 1] = np.pi / 2
    angles[40:80, 1] = -np.pi / 2
    angles[80:100, 1] = np.pi / 2 - rng.uniform(0, 1e-8, 20)
    urdf_rpy = lambda rpy: Rotation.from_euler("xyz", rpy).as_matrix()  # noqa: E731  Rz Ry Rx, as URDF
    for rpy in angles:
        R = urdf_rpy(rpy)
        np.testing.assert_allclose(urdf_rpy(rpy_from_matrix(R)), R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rpy_from_matrix(urdf_rpy([0.0, np.pi / 2, 0.0])), [0.0, np.pi / 2, 0.0], atol=1e-15)


# ---- rejected inputs -------------------------------------------------------------------------

_INERTIAL = '<inertial><origin xyz="0.1 0 0"/><mass value="{m}"/><inertia {i}/></inertial>'
_DIAG = 'ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"'
_LINKS = {
    "base": _INERTIAL.format(m=2.0, i='ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.04"'),
    "l1": _INERTIAL.format(m=0.4, i=_DIAG),
    "l2": _INERTIAL.format(m=0.2, i=_DIAG),
}
_JOINTS = {
    "j1": ("revolute", "base", "l1", '<origin xyz="0 0 -0.1"/><axis xyz="0 1 0"/>'
           '<limit lower="-3" upper="3" effort="5" velocity="5"/>'),
    "j2": ("continuous", "l1", "l2", '<origin xyz="0.25 0 0"/><axis xyz="0 1 0"/>'),
}


def _urdf(links=None, joints=None):
    """A valid two-joint URDF with links/joints replaced (value None: left out)."""
    links = {**_LINKS, **(links or {})}
    joints = {**_JOINTS, **(joints or {})}
    body = [f'<link name="{name}">{inner}</link>' for name, inner in links.items() if inner is not None]
    for name, spec in joints.items():
        if spec is not None:
            kind, parent, child, inner = spec
            body.append(f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
                        f"{inner}</joint>")
    return '<?xml version="1.0"?>\n<robot name="r">\n  ' + "\n  ".join(body) + "\n</robot>\n"


_J1 = _JOINTS["j1"][3]
BAD = {
    "prismatic": (_urdf(joints={"j1": ("prismatic", "base", "l1", _J1)}), "joint 'j1': type 'prismatic'"),
    "floating": (_urdf(joints={"j2": ("floating", "l1", "l2", "")}), "joint 'j2': type 'floating'"),
    "planar": (_urdf(joints={"j2": ("planar", "l1", "l2", "")}), "joint 'j2': type 'planar'"),
    "branch": (_urdf(links={"l3": _LINKS["l2"]}, joints={"j3": ("continuous", "base", "l3", "")}),
               "link 'base': 2 moving joints"),
    "branch_via_fixed": (_urdf(links={"m": "", "l3": _LINKS["l2"]},
                               joints={"jm": ("fixed", "l1", "m", ""), "j3": ("continuous", "m", "l3", "")}),
                         "link 'l1': 2 moving joints"),
    "moving_link_no_inertial": (_urdf(links={"l2": ""}), "link 'l2' has no <inertial>"),
    "root_no_inertial": (_urdf(links={"base": ""}), "link 'base' has no <inertial>"),
    "negative_moment": (_urdf(links={"l1": _INERTIAL.format(m=0.4, i=_DIAG.replace('"0.001"', '"-0.001"'))}),
                        "link 'l1': <inertia>: must be positive semi-definite"),
    "triangle": (_urdf(links={"l1": _INERTIAL.format(m=0.4, i=_DIAG.replace('"0.001"', '"0.05"'))}),
                 "link 'l1': <inertia>: principal moments"),
    "negative_mass": (_urdf(links={"l2": _INERTIAL.format(m=-0.2, i=_DIAG)}), "link 'l2': <mass> must be >= 0"),
    "nan_mass": (_urdf(links={"l2": _INERTIAL.format(m="nan", i=_DIAG)}), "link 'l2': <mass>: must be finite"),
    "missing_inertia_entry": (_urdf(links={"l1": _INERTIAL.format(m=0.4, i=_DIAG.replace('iyz="0" ', ""))}),
                              "link 'l1': <inertia> lacks iyz"),
    "no_mass": (_urdf(links={"l1": '<inertial><inertia ' + _DIAG + "/></inertial>"}), "link 'l1': <inertial> has no"),
    "fixed_child_bad_inertia": (_urdf(links={"cam": _INERTIAL.format(m=0.1, i=_DIAG.replace('"0.01"', '"-0.01"'))},
                                      joints={"jc": ("fixed", "l2", "cam", "")}), "link 'cam': <inertia>"),
    "unknown_link": (_urdf(joints={"j2": ("continuous", "l1", "l9", "")}), "joint 'j2': no link named 'l9'"),
    "two_parents": (_urdf(joints={"j3": ("fixed", "base", "l2", "")}), "link 'l2' is the child of two joints"),
    "loop": (_urdf(joints={"j3": ("fixed", "l2", "base", "")}), "no root link"),
    "two_roots": (_urdf(links={"stray": _LINKS["l2"]}), "several root links ('base', 'stray')"),
    "zero_axis": (_urdf(joints={"j2": ("continuous", "l1", "l2", '<axis xyz="0 0 0"/>')}), "joint 'j2': <axis"),
    "nan_origin": (_urdf(joints={"j2": ("continuous", "l1", "l2", '<origin xyz="nan 0 0"/>')}),
                   "joint 'j2': <origin> must be finite"),
    "negative_effort": (_urdf(joints={"j1": ("revolute", "base", "l1", _J1.replace('effort="5"', 'effort="-5"'))}),
                        "joint 'j1': <limit effort>"),
    "mimic": (_urdf(joints={"j2": ("continuous", "l1", "l2", '<mimic joint="j1"/>')}), "joint 'j2': <mimic>"),
    "duplicate_link": (_urdf().replace("</robot>", '<link name="l1"/></robot>'), "link 'l1' is defined twice"),
    "joint_without_child": (_urdf().replace('<child link="l2"/>', ""), "joint 'j2': no <child link"),
    "two_tool_links": (_urdf(links={"tool": "", "EE": ""},
                             joints={"jt": ("fixed", "l2", "tool", ""), "je": ("fixed", "l2", "EE", "")}),
                       "links 'tool', 'EE' could each be the tool point"),
    "bad_number": (_urdf().replace('value="0.4"', 'value="heavy"'), "not a valid URDF"),
    "invalid_xml": (_urdf()[:-20], "not valid XML"),
    "not_urdf": ('<?xml version="1.0"?>\n<mujoco model="x"/>\n', "not a URDF file (root element <mujoco>"),
    "binary": (b"\x00\xff\xfe garbage", "not valid XML"),
}


def _one_line_error(path, expected):
    with pytest.raises(ValueError) as info:
        rise_jax.load_model(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)), message
    assert expected in message, message
    return message


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_urdf_rejected_with_one_line(case, tmp_path):
    text, expected = BAD[case]
    path = tmp_path / "robot.urdf"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    _one_line_error(path, expected)


BAD_COMPANION = {
    "unknown_key": ("thrust_max = 3.0\n", "robot.limits.toml: top level: field 'thrust_max': unknown key"),
    "unknown_tool_link": ('[tool]\nlink = "hand"\n', "robot.limits.toml: tool: field 'link': no link 'hand'"),
    "tool_link_index": ("[tool]\nlink = 2\n", "robot.limits.toml: tool: field 'link': must be the name of a link"),
    "tool_offset": ('[tool]\nlink = "l1"\noffset = [1, "a", 2]\n', "tool: field 'offset': must be a number"),
    "bad_limits": ("[limits]\nthrust_max = -1.0\n", "(with robot.limits.toml): limits: field 'thrust_max'"),
    "limits_key": ("[limits]\nthrust = 3.0\n", "(with robot.limits.toml): limits: field 'thrust': unknown key"),
    "gravity": ("gravity = -9.81\n", "(with robot.limits.toml): top level: field 'gravity'"),
    "not_toml": ("[limits\n", "robot.limits.toml: not valid TOML"),
    "limits_not_table": ("limits = 3\n", "(with robot.limits.toml): limits: field 'limits': must be a table"),
}


@pytest.mark.parametrize("case", sorted(BAD_COMPANION))
def test_bad_companion_rejected_with_one_line(case, tmp_path):
    text, expected = BAD_COMPANION[case]
    path = tmp_path / "robot.urdf"
    path.write_text(_urdf())
    companion_path(path).write_text(text)
    with pytest.raises(ValueError) as info:
        rise_jax.load_model(path)
    message = str(info.value)
    assert "\n" not in message and expected in message and str(tmp_path) in message, message


def test_meshes_are_never_loaded(tmp_path):
    """Visual and collision meshes that do not exist do not matter."""
    geometry = '<geometry><mesh filename="package://absent/meshes/arm.stl" scale="1 1 1"/></geometry>'
    link = _LINKS["l1"] + f"<visual>{geometry}</visual><collision>{geometry}</collision>"
    (tmp_path / "meshes.urdf").write_text(_urdf(links={"l1": link}))
    (tmp_path / "plain.urdf").write_text(_urdf())
    assert_same_model(rise_jax.load_model(tmp_path / "meshes.urdf"), rise_jax.load_model(tmp_path / "plain.urdf"))


def test_missing_file_and_massless_fixed_frames(tmp_path):
    _one_line_error(tmp_path / "absent.urdf", "cannot read URDF file")
    # A moving link without <inertial> is fine when a link fixed to it carries the mass.
    path = tmp_path / "robot.urdf"
    path.write_text(_urdf(links={"l2": "", "l2_mass": _LINKS["l2"]}, joints={"jm": ("fixed", "l2", "l2_mass", "")}))
    _, params = rise_jax.load_model(path)
    path.write_text(_urdf())
    _, reference = rise_jax.load_model(path)
    np.testing.assert_allclose(params.link_inertia, reference.link_inertia, atol=1e-18)
    np.testing.assert_allclose(params.link_com, reference.link_com, atol=1e-18)
