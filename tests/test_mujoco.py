"""Cross-check against MuJoCo, an independent rigid-body engine.

The MJCF comes from the same model via ``rise_jax.robot.mjcf.to_mjcf``; MuJoCo cannot take a zero
principal moment (the paper's link 2), so both sides use ``lift_zero_moments`` params.
MuJoCo's free joint has qvel = [p_dot (world); omega (body)] = J qd with
J = blkdiag(I3, Q(phi), I_n). States, the disturbance (a generalised force) and accelerations
are converted with rise_jax.robot.mjcf, whose conversions are themselves checked against MuJoCo /
autodiff below; the inputs u are applied the way MuJoCo models them (a wrench on the base,
torques on the hinges), so B(q) is checked too.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import rise_jax
from rise_jax.physics.kinematics import euler_rate_matrix, euler_zyx_matrix, link_frames
from rise_jax.robot import mjcf

MODELS = ["paper", "arm3", "no_arm"]
SAMPLES = 60
TOL = 1e-8


def lifted(params):
    """Params with every inertia's zero principal moments lifted, as given to MuJoCo."""
    return params._replace(
        base_inertia=jnp.asarray(mjcf.lift_zero_moments(np.asarray(params.base_inertia))),
        link_inertia=jnp.asarray(
            np.array([mjcf.lift_zero_moments(i) for i in np.asarray(params.link_inertia)]).reshape(-1, 3, 3)
        ),
    )


def mujoco_model(model, params):
    m = mujoco.MjModel.from_xml_string(mjcf.to_mjcf(model, params))
    assert m.nv == model.n_dof and m.nq == model.n_dof + 1
    return m, mujoco.MjData(m)


def velocity_map(n, q):
    """J = blkdiag(I3, Q(phi), I_n): MuJoCo's qvel = J qd."""
    J = np.eye(6 + n)
    J[3:6, 3:6] = np.asarray(euler_rate_matrix(jnp.asarray(q[3:6])))
    return J


def _fd_batch(model, params, q, qd, u, delta):
    return jax.vmap(lambda *a: rise_jax.forward_dynamics(model, params, *a))(q, qd, u, delta)


# Model static (hashed by identity), params traced: one compile per model and batch shape.
fd_batch = jax.jit(_fd_batch, static_argnums=0)


def mujoco_accelerations(m, d, model, q, qd, u, delta):
    """Our qdd as MuJoCo computes it, sample by sample (q, qd, u, delta stacked on axis 0).

    The inputs go in as MuJoCo sees them, independently of our B(q): thrust T b3 and body
    torque tau_phi as a world-frame wrench on the base (xfrc_applied, at the base CoM), joint
    torques on the hinge dofs. Only Delta, a generalised force in q coordinates, is converted.
    """
    out = np.empty_like(q)
    for k in range(q.shape[0]):
        qpos, qvel = mjcf.to_mujoco_state(q[k], qd[k])
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        R = np.asarray(euler_zyx_matrix(jnp.asarray(q[k, 3:6])))
        d.xfrc_applied[:] = 0.0
        d.xfrc_applied[1, :3] = R[:, 2] * u[k, 0]
        d.xfrc_applied[1, 3:] = R @ u[k, 1:4]
        frc = mjcf.to_mujoco_force(q[k], delta[k])
        frc[6:] += u[k, 4:]
        d.qfrc_applied[:] = frc
        mujoco.mj_forward(m, d)
        out[k] = mjcf.from_mujoco_acceleration(q[k], qd[k], d.qacc.copy())
    return out


def assert_matches(ours, ref, tol=TOL):
    scale = np.max(np.abs(ref))
    rel = np.max(np.abs(ours - ref)) / scale
    assert rel <= tol, f"max-abs error / max-abs reference = {rel:.3e} > {tol:.0e}"
    np.testing.assert_allclose(ours, ref, rtol=tol, atol=tol * scale)
    return rel


@pytest.mark.parametrize("name", MODELS)
def test_forward_dynamics_matches_mujoco(name, request, sample_states):
    model, params = request.getfixturevalue(name)
    params = lifted(params)
    m, d = mujoco_model(model, params)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(1), SAMPLES)

    ours = np.asarray(fd_batch(model, params, q, qd, u, delta))
    ref = mujoco_accelerations(m, d, model, q, qd, u, delta)
    assert np.all(np.isfinite(ref)) and np.max(np.abs(ref)) > 1.0
    assert_matches(ours, ref)


def test_mujoco_comparison_can_fail(arm3, sample_states):
    """A 1 mm CoM error on one link is far outside the tolerance: the check has teeth."""
    model, params = arm3
    params = lifted(params)
    m, d = mujoco_model(model, params)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(2), SAMPLES)  # same shapes: no recompile
    wrong = params._replace(link_com=params.link_com.at[2, 1].add(1e-3))
    ours = np.asarray(fd_batch(model, wrong, q, qd, u, delta))
    ref = mujoco_accelerations(m, d, model, q, qd, u, delta)
    assert np.max(np.abs(ours - ref)) / np.max(np.abs(ref)) > 1e3 * TOL


@pytest.mark.parametrize("name", MODELS)
def test_mass_matrix_matches_mujoco(name, request, sample_states):
    """M_q = J^T M_mj J (kinetic energy is coordinate-free, qvel = J qd)."""
    model, params = request.getfixturevalue(name)
    params = lifted(params)
    m, d = mujoco_model(model, params)
    q, qd, _, _ = sample_states(model, params, np.random.default_rng(3), SAMPLES)

    ours = np.asarray(jax.jit(jax.vmap(lambda x: rise_jax.mass_matrix(model, params, x)))(q))
    ref = np.empty_like(ours)
    full = np.zeros((m.nv, m.nv))
    for k in range(SAMPLES):
        d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(q[k], qd[k])
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        J = velocity_map(model.n_joints, q[k])
        ref[k] = J.T @ full @ J
    for k in range(SAMPLES):
        assert_matches(ours[k], ref[k])


@pytest.mark.parametrize("name", MODELS)
def test_kinematics_match_mujoco(name, request, sample_states):
    """Link frames, joint axes, link CoMs and the system CoM equal MuJoCo's."""
    model, params = request.getfixturevalue(name)
    params = lifted(params)
    m, d = mujoco_model(model, params)
    q, qd, _, _ = sample_states(model, params, np.random.default_rng(4), 20)
    n = model.n_joints
    for k in range(q.shape[0]):
        d.qpos[:], d.qvel[:] = mjcf.to_mujoco_state(q[k], qd[k])
        mujoco.mj_forward(m, d)
        frames = link_frames(model, params, jnp.asarray(q[k]))
        np.testing.assert_allclose(d.xmat[1].reshape(3, 3), frames.base_rotation, atol=1e-12)
        np.testing.assert_allclose(d.xpos[1], q[k, :3], atol=1e-12)
        np.testing.assert_allclose(d.xpos[2:].reshape(n, 3), frames.joint_origin, atol=1e-12)
        np.testing.assert_allclose(d.xmat[2:].reshape(n, 3, 3), frames.link_rotation, atol=1e-12)
        # Joint 0 is the free joint; hinges are 1..n.
        np.testing.assert_allclose(d.xaxis[1:].reshape(n, 3), frames.joint_axis, atol=1e-12)
        np.testing.assert_allclose(d.xanchor[1:].reshape(n, 3), frames.joint_origin, atol=1e-12)
        np.testing.assert_allclose(d.xipos[2:].reshape(n, 3), frames.link_com, atol=1e-12)
        com = rise_jax.system_com(model, params, jnp.asarray(q[k]))
        np.testing.assert_allclose(d.subtree_com[1], com, atol=1e-12)


def test_state_and_force_conversions():
    """The conversions used above, checked independently of rise_jax.robot.mjcf's own formulas."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        phi = np.concatenate([rng.uniform(-1.3, 1.3, 2), rng.uniform(-np.pi, np.pi, 1)])
        phi_dot = rng.normal(size=3)
        q = np.concatenate([rng.normal(size=3), phi, rng.normal(size=2)])
        qd = np.concatenate([rng.normal(size=3), phi_dot, rng.normal(size=2)])
        qpos, qvel = mjcf.to_mujoco_state(q, qd)
        # Quaternion: MuJoCo's own quaternion -> matrix gives back R(phi).
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, qpos[3:7])
        R, R_dot = jax.jvp(euler_zyx_matrix, (jnp.asarray(phi),), (jnp.asarray(phi_dot),))
        np.testing.assert_allclose(mat.reshape(3, 3), R, atol=1e-14)
        # Body angular velocity: skew(omega_b) = R^T R_dot.
        W = np.asarray(R).T @ np.asarray(R_dot)
        np.testing.assert_allclose(W, -W.T, atol=1e-13)
        np.testing.assert_allclose(qvel[3:6], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-13)
        np.testing.assert_allclose(qvel[[0, 1, 2, 6, 7]], qd[[0, 1, 2, 6, 7]])
        # Force: power is the same in both coordinates.
        F = rng.normal(size=8)
        assert np.isclose(mjcf.to_mujoco_force(q, F) @ qvel, F @ qd, rtol=1e-12, atol=1e-12)
        # Acceleration: MuJoCo's qacc is d/dt qvel; omega_b_dot by differentiating vee(R^T R_dot).
        qdd = rng.normal(size=8)

        def body_rate(phi, phi_dot):
            R, R_dot = jax.jvp(euler_zyx_matrix, (phi,), (phi_dot,))
            W = R.T @ R_dot
            return jnp.array([W[2, 1], W[0, 2], W[1, 0]])

        primal = (jnp.asarray(phi), jnp.asarray(phi_dot))
        _, omega_dot = jax.jvp(body_rate, primal, (jnp.asarray(phi_dot), jnp.asarray(qdd[3:6])))
        qacc = qdd.copy()
        qacc[3:6] = omega_dot
        np.testing.assert_allclose(mjcf.from_mujoco_acceleration(q, qd, qacc), qdd, rtol=1e-12, atol=1e-12)


def test_mjcf_model_name_is_escaped(no_arm):
    """Model names come from files (the ``name`` key or the file stem): quotes, & and < must survive."""
    import dataclasses
    import xml.etree.ElementTree as ET

    model, params = no_arm
    for name in ['arm "v2"', "Tom & Jerry's <arm>"]:
        xml = mjcf.to_mjcf(dataclasses.replace(model, name=name), params)
        assert ET.fromstring(xml).get("model") == name
        mujoco.MjModel.from_xml_string(xml)
