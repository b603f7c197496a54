"""The rotor plant against MuJoCo: same rotors, same rotor commands, same trajectory.

Our side: :class:`rise_jax.loop.actuators.Actuator` with a rotor set, fed rotor thrust and
joint torque setpoints directly (no allocation), integrated by
:func:`rise_jax.loop.plant.make_plant_step` with no disturbance. Each rotor's thrust
follows its setpoint through the actuator's exact first-order response, evaluated at the
RK4 stage times.

MuJoCo's side, built independently of our wrench code: the MJCF of ``rise_jax.robot.mjcf.to_mjcf``
with one site per rotor at its position (site frame = base CoM frame) and one actuator per
rotor on it, ``dyntype="filter"`` (act' = (ctrl - act) / tau, act the thrust, integrated by
MuJoCo's RK4 as part of the state) and ``gear = [a; s k_m a]``: a force f a at the site and
a drag torque s k_m f a, both in the site frame; MuJoCo itself adds the moment p x f a about
the base CoM. The joint torques go through ``<motor>`` actuators on the hinges. The
thrusts here are those of a symmetric motor lag (tau_up = tau_down), which is what a
MuJoCo filter models.

Compared at every control step: base position, attitude (rotation matrix and our ZYX Euler
angles), joint angles and the rotor thrust states.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import rise_jax
from rise_jax.loop.actuators import Actuator, ActuatorParams, ActuatorState, Setpoint
from rise_jax.loop.plant import make_plant_step
from rise_jax.physics.dynamics import gravity_vector
from rise_jax.physics.kinematics import euler_zyx_matrix
from rise_jax.robot import mjcf
from rise_jax.robot.rotors import YAW_COEFFICIENT, make_rotors, rotor_preset

DATA = Path(__file__).parent / "data"
DT = 1e-3  # s, plant (and MuJoCo) step
DURATION = 1.0  # s
TAU = 0.02  # s, the motor time constant, up and down
POSE_TOL = 1e-6  # m and rad
THRUST_TOL = 1e-6  # relative to the largest thrust


def lifted(params):
    """Params with zero principal moments lifted as MuJoCo needs (the same on both sides)."""
    return params._replace(
        base_inertia=jnp.asarray(mjcf.lift_zero_moments(np.asarray(params.base_inertia))),
        link_inertia=jnp.asarray(
            np.array([mjcf.lift_zero_moments(i) for i in np.asarray(params.link_inertia)]).reshape(-1, 3, 3)
        ),
    )


def tilted_hex():
    """A hex X with its rotors 6 degrees off vertical (alternately about their arms) and
    0.03 m above the base CoM: the lateral-force path of the plant input and p x a with p_z."""
    base = rotor_preset("hex_x")
    r = base.count
    angle = np.deg2rad(180.0 / r + 360.0 * np.arange(r) / r)
    radial = np.stack([np.cos(angle), np.sin(angle), np.zeros(r)], axis=1)
    tilt = np.deg2rad(6.0) * np.where(np.arange(r) % 2 == 0, 1.0, -1.0)
    # +z turned about the radial direction by -t: a = cos(t) z - sin(t) (radial x z).
    tangential = np.cross(radial, [0.0, 0.0, 1.0])
    axis = np.cos(tilt)[:, None] * np.array([0.0, 0.0, 1.0]) - np.sin(tilt)[:, None] * tangential
    position = base.position + np.array([0.0, 0.0, 0.03])
    return make_rotors(position, axis, base.yaw_sign, YAW_COEFFICIENT, 0.0, base.thrust_max, TAU, TAU, name="tilted")


@functools.lru_cache(maxsize=None)
def setup(case):
    """(model, lifted params, rotors) of a case: one object per case, so one compile each."""
    model_name, rotor_name = case
    model, params = rise_jax.paper_model() if model_name == "paper" else rise_jax.load_model(DATA / "no_arm.toml")
    rotors = tilted_hex() if rotor_name == "tilted" else rotor_preset(rotor_name).with_time_constants(TAU, TAU)
    return model, lifted(params), rotors


# --- MuJoCo ---------------------------------------------------------------------------------


def rotor_mjcf(model, params, rotors, dt=DT) -> str:
    """to_mjcf's document plus the rotors (site actuators) and the joint motors."""
    # A MuJoCo filter has one time constant: the motor lag must be symmetric.
    assert np.array_equal(rotors.time_constant_up, rotors.time_constant_down)
    root = ET.fromstring(mjcf.to_mjcf(model, params))
    option = root.find("option")
    option.set("timestep", repr(float(dt)))
    option.set("integrator", "RK4")
    option.set("gravity", f"0 0 {-float(model.gravity)!r}")
    base = next(b for b in root.iter("body") if b.get("name") == "base")
    actuators = ET.SubElement(root, "actuator")
    for i in range(rotors.count):
        ET.SubElement(base, "site", name=f"rotor{i}", pos=" ".join(repr(float(x)) for x in rotors.position[i]))
        a = rotors.axis[i]
        drag = rotors.yaw_sign[i] * rotors.yaw_coefficient[i] * a
        ET.SubElement(
            actuators,
            "general",
            name=f"rotor{i}",
            site=f"rotor{i}",
            dyntype="filter",
            dynprm=repr(float(rotors.time_constant_up[i])),
            gaintype="fixed",
            gainprm="1",
            biastype="none",
            gear=" ".join(repr(float(x)) for x in np.concatenate([a, drag])),
        )
    for j in range(model.n_joints):
        ET.SubElement(actuators, "motor", name=f"joint{j + 1}", joint=f"joint{j + 1}", gear="1")
    return ET.tostring(root, encoding="unicode")


def mujoco_rollout(model, params, rotors, q0, thrust0, commands, torques, substeps):
    """MuJoCo's (q, R, thrusts) after each control period, stacked; q's attitude as our
    ZYX Euler angles of its quaternion, R the rotation matrix."""
    m = mujoco.MjModel.from_xml_string(rotor_mjcf(model, params, rotors))
    assert m.nu == rotors.count + model.n_joints and m.na == rotors.count
    assert np.all(m.actuator_dyntype[: rotors.count] == mujoco.mjtDyn.mjDYN_FILTER)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(q0, np.zeros_like(q0))
    act = m.actuator_actadr[: rotors.count]
    d.act[act] = thrust0
    r = rotors.count
    poses, rotations, thrusts = [], [], []
    for cmd, tau in zip(commands, torques):
        d.ctrl[:r] = cmd
        d.ctrl[r:] = tau
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, d.qpos[3:7])
        R = mat.reshape(3, 3)
        rotations.append(R)
        poses.append(np.concatenate([d.qpos[:3], euler_zyx(R), d.qpos[7:]]))
        thrusts.append(d.act[act].copy())
    return np.array(poses), np.array(rotations), np.array(thrusts)


def euler_zyx(R):
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll), away from pitch = +-pi/2."""
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    return np.array([roll, pitch, np.arctan2(R[1, 0], R[0, 0])])


# --- ours -----------------------------------------------------------------------------------

_ROLLOUTS = {}


def our_rollout(model, rotors, substeps):
    """jit(rollout)(params, actuator_params, q0, thrust0, commands, torques) -> (q, R, thrust).

    One compiled program per (model, rotors, substeps); actuator parameters are traced.
    """
    key = (id(model), id(rotors), substeps)
    if key in _ROLLOUTS:
        return _ROLLOUTS[key][-1]
    actuator = Actuator(model, rotors)
    step = make_plant_step(model, DT, substeps)
    period = DT * substeps

    def disturbance(t):
        return jnp.zeros(model.n_dof)

    def rollout(params, actuator_params, q0, thrust0, commands, torques):
        def body(carry, x):
            q, qd, state, t = carry
            cmd, tau = x
            setpoint = Setpoint(rotor_thrust=cmd, joint_torque=tau, delivered=jnp.zeros(4))

            def stage_input(s, qq, vv):
                return actuator.plant_input(actuator_params, state, setpoint, s, qq, vv)

            q, qd = step(params, q, qd, stage_input, t, disturbance)
            state = actuator.advance(actuator_params, state, setpoint, period)
            return (q, qd, state, t + period), (q, euler_zyx_matrix(q[3:6]), state.rotor_thrust)

        state0 = ActuatorState(thrust0, jnp.zeros(model.n_joints))
        carry = (q0, jnp.zeros_like(q0), state0, jnp.zeros(()))
        _, out = jax.lax.scan(body, carry, (commands, torques))
        return out

    fn = jax.jit(rollout)
    _ROLLOUTS[key] = (model, rotors, fn)  # keep model and rotors alive: the key holds their ids
    return fn


# --- the scenario ---------------------------------------------------------------------------


def scenario(model, params, rotors, substeps):
    """q0, the initial thrusts and per-period (rotor commands, joint torques).

    Rotor commands: hover (weight / r) plus a distinct sinusoid per rotor, a step of one
    rotor and a yaw step (even rotors up, odd ones down), so the lag matters and the vehicle
    rolls, pitches and yaws. The arm starts hanging straight down (the thrust line through
    the system CoM); joint torques: those holding q0 against gravity plus small sinusoids
    (open loop: the arm swings by a few tenths of a radian).
    """
    r, n = rotors.count, model.n_joints
    hover = float(params.total_mass) * model.gravity / (r * float(np.mean(rotors.axis[:, 2])))
    periods = int(round(DURATION / (DT * substeps)))
    t = np.arange(periods) * DT * substeps
    i = np.arange(r)
    commands = hover * (1.0 + 0.01 * np.sin(2 * np.pi * (1.5 + 0.7 * i)[None, :] * t[:, None] + i[None, :]))
    commands[t >= 0.2, 0] += 0.015 * hover
    commands[t >= 0.55] += 0.05 * hover * np.where(i % 2 == 0, 1.0, -1.0)  # yaw (spins alternate)
    q0 = np.zeros(model.n_dof)
    hold = np.asarray(gravity_vector(model, params, jnp.asarray(q0)))[6:]
    j = np.arange(n)
    torques = hold[None, :] + 0.02 * 0.25**j * np.sin(2 * np.pi * (1.0 + 0.5 * j)[None, :] * t[:, None])
    thrust0 = np.full(r, hover)
    return q0, thrust0, commands, torques


def differences(ours, ref):
    """Max differences: position (m), angles (rad), rotation matrix, joints (rad), thrust (rel.)."""
    (q, R, f), (q_mj, R_mj, f_mj) = ours, ref
    dangle = (q[:, 3:6] - q_mj[:, 3:6] + np.pi) % (2 * np.pi) - np.pi
    return {
        "position": float(np.max(np.abs(q[:, :3] - q_mj[:, :3]))),
        "euler": float(np.max(np.abs(dangle))),
        "rotation": float(np.max(np.abs(R - R_mj))),
        "joints": float(np.max(np.abs(q[:, 6:] - q_mj[:, 6:]), initial=0.0)),
        "thrust": float(np.max(np.abs(f - f_mj)) / np.max(np.abs(f_mj))),
    }


def run_case(case, substeps, tau_ours=TAU, our_rotors=None):
    """(max differences, MuJoCo's poses) of a case; ``tau_ours``, ``our_rotors``: our side only."""
    model, params, rotors = setup(case)
    q0, thrust0, commands, torques = scenario(model, params, rotors, substeps)
    ref = mujoco_rollout(model, params, rotors, q0, thrust0, commands, torques, substeps)
    r = rotors.count
    actuator_params = ActuatorParams(jnp.full(r, tau_ours), jnp.full(r, tau_ours), jnp.zeros(()))
    fn = our_rollout(model, rotors if our_rotors is None else our_rotors, substeps)
    inputs = (jnp.asarray(x) for x in (q0, thrust0, commands, torques))
    ours = tuple(np.asarray(x) for x in fn(params, actuator_params, *inputs))
    return differences(ours, ref), ref[0]


def _report(diff):
    return ", ".join(f"{k} {v:.2e}" for k, v in diff.items())


CASES = [
    (("paper", "hex_x"), 1),
    (("paper", "hex_x"), 2),
    (("no_arm", "quad_x"), 1),
    (("no_arm", "quad_x"), 2),
    (("paper", "tilted"), 1),
]


@pytest.mark.parametrize("case, substeps", CASES, ids=[f"{m}-{r}-{s}ms" for (m, r), s in CASES])
def test_rotor_plant_matches_mujoco(case, substeps):
    diff, poses = run_case(case, substeps)
    # The scenario must actually move the vehicle: attitude and position well beyond the tolerance.
    motion = np.max(np.abs(poses[:, 3:6] - poses[0, 3:6]), axis=0)
    assert np.all(motion > 5e-3), f"the vehicle barely turns: {motion}"
    assert np.max(np.abs(poses[:, :3] - poses[0, :3])) > 1e-2
    message = f"max differences to MuJoCo over {DURATION} s: {_report(diff)}"
    assert max(diff["position"], diff["euler"], diff["rotation"], diff["joints"]) <= POSE_TOL, message
    assert diff["thrust"] <= THRUST_TOL, message


def test_rotor_comparison_can_fail():
    """A 10 % different motor time constant on our side alone is far outside the tolerance."""
    diff, _ = run_case(("paper", "hex_x"), 1, tau_ours=1.1 * TAU)  # same program as above: no recompile
    assert diff["thrust"] > 1e3 * THRUST_TOL and diff["euler"] > 1e2 * POSE_TOL, _report(diff)


def test_rotor_yaw_sign_mismatch_is_caught():
    """One rotor's spin flipped on our side alone: the yaw drifts far beyond the tolerance."""
    _, _, rotors = setup(("no_arm", "quad_x"))
    sign = rotors.yaw_sign.copy()
    sign[0] = -sign[0]
    flipped = make_rotors(rotors.position, rotors.axis, sign, rotors.yaw_coefficient, rotors.thrust_min,
                          rotors.thrust_max, TAU, TAU)  # fmt: skip
    diff, _ = run_case(("no_arm", "quad_x"), 1, our_rotors=flipped)
    assert diff["euler"] > 1e3 * POSE_TOL, _report(diff)
    assert diff["thrust"] <= THRUST_TOL, _report(diff)  # the thrusts themselves still agree


def test_euler_helper_inverts_our_matrix():
    """euler_zyx, used on MuJoCo's attitude, is the inverse of our euler_zyx_matrix."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        phi = np.concatenate([rng.uniform(-1.3, 1.3, 2), rng.uniform(-np.pi, np.pi, 1)])
        np.testing.assert_allclose(euler_zyx(np.asarray(euler_zyx_matrix(jnp.asarray(phi)))), phi, atol=1e-12)
