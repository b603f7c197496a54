"""Properties of the EoM (1) and of the CoM-decoupled form, Proposition 1 / eq. (3)-(5).

All in float64 (conftest enables x64) except where a test casts to float32 explicitly.

Compilation dominates the run time, so every per-state property is computed by one
jitted, vmapped function per model (``state_checks``, shared through the module-scoped
``checks`` fixture) and the tests below only assert on its outputs.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rise_jax import (
    coriolis_term,
    decoupled_accelerations,
    decoupled_form,
    energy,
    euler_rate_matrix,
    euler_zyx_matrix,
    forward_dynamics,
    gravity_vector,
    input_matrix,
    mass_matrix,
    split_disturbance,
    system_com,
)
from rise_jax.physics.kinematics import euler_rate_matrix_inverse

ALL = ["paper", "arm3", "no_arm"]
SAMPLES = 50


def com_acceleration(model, params, q, qd, qdd):
    """p_c'' = J_c(q) qdd + (d/dt J_c) qd, by differentiating p_c(q) twice along the motion."""

    def com_velocity(x, xd):
        return jax.jvp(lambda y: system_com(model, params, y), (x,), (xd,))[1]

    return jax.jvp(com_velocity, (q, qd), (qd, qdd))[1]


def assert_close(a, b, rtol, scale=None):
    """Per-component |a - b| <= rtol (|b| + max|b|) (or rtol * scale in place of max|b|)."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b)) if scale is None else scale
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


def state_checks(model, params, q, qd, u, delta, qd_other):
    """Every per-state quantity the tests compare, at one state (vmapped by ``checks``)."""
    out = {}
    qdd = forward_dynamics(model, params, q, qd, u, delta)
    out["qdd"] = qdd
    out["M"] = mass_matrix(model, params, q)

    # Power balance: dE/dt along (1) = qd . (B u + Delta).
    _, out["E_dot"] = jax.jvp(lambda x, xd: energy(model, params, x, xd), (q, qd), (qd, qdd))
    out["power"] = qd @ (input_matrix(model, q) @ u + delta)

    # C qd against the Euler-Lagrange form, by autodiff of M here: d/dt(M) qd - d/dq(1/2 qd^T M qd).
    out["C"] = coriolis_term(model, params, q, qd)
    _, mdot_qd = jax.jvp(lambda x: mass_matrix(model, params, x) @ qd, (q,), (qd,))
    out["C_lagrangian"] = mdot_qd - jax.grad(lambda x: 0.5 * qd @ mass_matrix(model, params, x) @ qd)(q)

    # G = dV/dq with V = energy at rest.
    out["G"] = gravity_vector(model, params, q)
    out["grad_V"] = jax.grad(lambda y: energy(model, params, y, jnp.zeros_like(qd)))(q)

    # Proposition 1.
    pc_dd = com_acceleration(model, params, q, qd, qdd)
    form = decoupled_form(model, params, q, qd)
    R = euler_zyx_matrix(q[3:6])
    b3 = jnp.array([0.0, 0.0, 1.0])
    m_L = params.total_mass
    T = u[0]
    out["pc_dd"] = pc_dd
    out["prop1_lhs"] = m_L * pc_dd + m_L * model.gravity * b3
    out["prop1_rhs"] = R @ b3 * T + delta[:3]
    out["com_form"], out["com"] = form.com, system_com(model, params, q)
    out["com_velocity_form"] = form.com_velocity
    out["com_velocity"] = jax.jvp(lambda y: system_com(model, params, y), (q,), (qd,))[1]
    out["eta_pc"], out["eta_r"] = decoupled_accelerations(model, params, q, qd, u, delta)
    out["m_pc_xy"], out["B_u_T"] = m_L * pc_dd[:2], form.B_u * T + delta[:2]  # (4a)

    # (3b) solved for r'' with the derived and with the paper's printed disturbance split.
    delta_t, delta_r = split_disturbance(form.S, delta)
    input_r = form.S.T @ R[:, 2] * T + form.Q_tilde @ u[1:]

    def r_acc(delta_r):
        return jnp.linalg.solve(form.M_r, input_r + delta_r - form.Cr_rdot)

    out["r_split"] = r_acc(delta_r)
    out["r_paper"] = r_acc(delta[3:])  # Delta_r = [0 I] Delta
    out["pc_paper"] = (R @ b3 * T + delta[:3] + form.S @ delta[3:]) / m_L - model.gravity * b3  # Delta_t = [I S] Delta

    # (4b)/(5b) on q_f = [p_c,z; r]: M_f q_f'' + C_f - Delta_f is what the input term must equal.
    qf_dd = jnp.concatenate([pc_dd[2:3], qdd[3:]])
    delta_f = jnp.concatenate([delta_t[2:3], delta_r])
    out["lhs_f"] = form.M_f @ qf_dd + form.C_f - delta_f
    vertical = R[2, 2]  # b3^T R b3
    u_bar = jnp.concatenate([(vertical * T)[None], u[1:]])
    out["rhs_5b"] = form.B_f @ u_bar
    out["B_f_inverse_B_f"] = form.B_f_inverse @ form.B_f
    out["Q_inverse_Q"] = euler_rate_matrix_inverse(q[3:6]) @ euler_rate_matrix(q[3:6])
    B_printed = form.B_f.at[1:, 0].set(form.S.T @ R[:, 2])  # the paper's text: S^T R b3, no division
    out["rhs_5b_printed"] = B_printed @ u_bar

    # C_r~ r' at the same (q, r') but another p_dot, hence another p_c'.
    other = decoupled_form(model, params, q, qd_other)
    out["Cr_rdot"], out["Cr_rdot_other"] = form.Cr_rdot, other.Cr_rdot
    out["com_velocity_other"] = other.com_velocity
    return out


@pytest.fixture(scope="module", params=ALL)
def checks(request, sample_states):
    name = request.param
    model, params = request.getfixturevalue(name)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(14), SAMPLES)
    # Sample 0 level (roll = pitch = 0), sample 1 the same state tilted by 0.5 rad in roll.
    q[0, 3:5] = 0.0
    q[1], qd[1], u[1], delta[1] = q[0], qd[0], u[0], delta[0]
    q[1, 3] = 0.5
    qd_other = qd.copy()
    qd_other[:, :3] = np.random.default_rng(15).normal(0.0, 3.0, (SAMPLES, 3))
    fn = jax.jit(jax.vmap(lambda *a: state_checks(model, params, *a)))
    out = {k: np.asarray(v) for k, v in fn(q, qd, u, delta, qd_other).items()}
    return name, out, (model, params, q, qd, u, delta)


# --------------------------------------------------------------------------- EoM (1)


def test_mass_matrix_symmetric_positive_definite(checks):
    _, r, _ = checks
    for M in r["M"]:
        assert np.max(np.abs(M - M.T)) <= 1e-14 * np.max(np.abs(M))
        eig = np.linalg.eigvalsh(M)
        assert eig[0] > 1e-9 * eig[-1], eig
        np.linalg.cholesky(M)


def test_power_balance(checks):
    """dE/dt along (1) equals the power of the applied forces, qd . (B u + Delta)."""
    _, r, _ = checks
    assert_close(r["E_dot"], r["power"], 1e-10)


def test_coriolis_term_is_euler_lagrange(checks):
    """C qd equals d/dt(M) qd - d/dq(1/2 qd^T M qd) of the kinetic energy (autodiff of M)."""
    _, r, _ = checks
    assert np.max(np.abs(r["C"])) > 1e-2
    assert_close(r["C"], r["C_lagrangian"], 1e-11)


def test_gravity_vector_is_gradient_of_potential(checks):
    _, r, _ = checks
    assert np.max(np.abs(r["G"])) > 1.0
    assert_close(r["G"], r["grad_V"], 1e-12)


@pytest.mark.parametrize("checks", ["no_arm"], indirect=True)
def test_no_arm_is_a_rigid_body(checks):
    """Without an arm, (1) is one rigid body, written out here independently:
    M = blkdiag(m I_3, Q^T J Q) (w = Q phi' in the body frame), G = m g b3, and
    Newton-Euler m p'' = R b3 T + f - m g b3, J w' + w x J w = tau_b, w = Q phi'."""
    name, r, (model, params, q, qd, u, delta) = checks
    assert name == "no_arm" and model.n_joints == 0
    m, inertia = float(params.base_mass), np.asarray(params.base_inertia)
    assert np.count_nonzero(inertia - np.diag(np.diag(inertia))) == 6  # a full inertia, products included
    for k in range(q.shape[0]):
        phi, phi_dot = q[k, 3:6], qd[k, 3:6]
        R = Rotation.from_euler("ZYX", phi[::-1]).as_matrix()  # Rz(yaw) Ry(pitch) Rx(roll)
        Q, Q_dot = (np.asarray(x) for x in jax.jvp(euler_rate_matrix, (jnp.asarray(phi),), (jnp.asarray(phi_dot),)))
        # w = Q phi' is the body angular velocity: R^T R' = skew(w).
        R_dot = np.asarray(jax.jvp(euler_zyx_matrix, (jnp.asarray(phi),), (jnp.asarray(phi_dot),))[1])
        omega = Q @ phi_dot
        skew = R.T @ R_dot
        np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], omega, rtol=1e-12, atol=1e-12)
        M = np.zeros((6, 6))
        M[:3, :3], M[3:, 3:] = m * np.eye(3), Q.T @ inertia @ Q
        assert_close(r["M"][k], M, 1e-13)
        assert_close(r["G"][k], [0.0, 0.0, m * model.gravity, 0.0, 0.0, 0.0], 1e-13)
        p_dd = (R[:, 2] * u[k, 0] + delta[k, :3]) / m - np.array([0.0, 0.0, model.gravity])
        torque = u[k, 1:4] + np.linalg.solve(Q.T, delta[k, 3:6])  # Delta's Euler part as a body torque
        omega_dot = np.linalg.solve(inertia, torque - np.cross(omega, inertia @ omega))
        phi_dd = np.linalg.solve(Q, omega_dot - Q_dot @ phi_dot)
        assert_close(r["qdd"][k], np.concatenate([p_dd, phi_dd]), 1e-11)


# --------------------------------------------------------------------------- Proposition 1


def test_proposition1_translational(checks):
    """(3a): m_L p_c'' + m_L g b3 = R b3 T + Delta_t with Delta_t = Delta[:3]."""
    _, r, _ = checks
    assert_close(r["prop1_lhs"], r["prop1_rhs"], 1e-11)


def test_com_and_com_velocity(checks):
    _, r, _ = checks
    assert_close(r["com_form"], r["com"], 1e-13)
    assert_close(r["com_velocity_form"], r["com_velocity"], 1e-12)


def test_eta_form_equals_q_form(checks):
    """decoupled_accelerations (eq. (3)) give the same motion as forward_dynamics (eq. (1))."""
    _, r, _ = checks
    assert_close(r["eta_pc"], r["pc_dd"], 1e-11)
    assert_close(r["eta_r"], r["qdd"][:, 3:], 1e-10)


def test_4a_horizontal(checks):
    """(4a): m_L p_c,xy'' = B_u T + Delta_t,xy."""
    _, r, _ = checks
    assert_close(r["m_pc_xy"], r["B_u_T"], 1e-11)


def test_disturbance_split(checks):
    """split_disturbance satisfies the EoM; the paper's printed split does not."""
    name, r, _ = checks
    assert_close(r["r_split"], r["qdd"][:, 3:], 1e-10)
    if name == "no_arm":
        return  # S = 0 without an arm: both splits coincide
    # Delta_r = [0 I] Delta misses S^T Delta[:3].
    assert np.max(np.abs(r["r_paper"] - r["qdd"][:, 3:])) > 1e-3 * np.max(np.abs(r["qdd"][:, 3:]))
    # Delta_t = [I S] Delta is off by S Delta[3:] / m_L: small here (Delta[3:] is small) but
    # 1e5 times the tolerance the derived split meets.
    assert np.max(np.abs(r["pc_paper"] - r["pc_dd"])) > 1e-6 * np.max(np.abs(r["pc_dd"]))


def test_closed_form_inverses(checks):
    """B_f^{-1} (the controller's solve) and Q^{-1}, written out, invert B_f and Q."""
    _, r, (model, *_) = checks
    assert_close(r["B_f_inverse_B_f"], np.broadcast_to(np.eye(model.n_joints + 4), r["B_f_inverse_B_f"].shape), 1e-12)
    assert_close(r["Q_inverse_Q"], np.broadcast_to(np.eye(3), r["Q_inverse_Q"].shape), 1e-12)


def test_5b_input_matrix(checks):
    """(5b), B_f acting on u_bar = [b3^T R b3 T; tau], equals (4b) / the EoM; the printed B_f does not."""
    name, r, _ = checks
    assert_close(r["rhs_5b"], r["lhs_f"], 1e-10)
    if name == "no_arm":
        return  # S = 0: the lower-left block vanishes either way
    # The printed form is off by S^T R b3 T (b3^T R b3 - 1) in the rotational rows
    # (the first row, m_L (p_c,z'' + g), is the same in both).
    scale = np.max(np.abs(r["lhs_f"][:, 1:]))
    err = np.max(np.abs(r["rhs_5b_printed"] - r["lhs_f"])[:, 1:], axis=1)
    assert np.max(err) > 1e-2 * scale
    assert np.all(err[1:] > 1e-8 * scale)  # every tilted sample (sample 0 is level)
    # Level state: b3^T R b3 = 1 and both forms agree; the same state tilted 0.5 rad does not.
    assert_close(r["rhs_5b_printed"][0], r["lhs_f"][0], 1e-10)
    assert np.max(np.abs(r["rhs_5b_printed"][1] - r["lhs_f"][1])[1:]) > 1e-2 * np.max(np.abs(r["lhs_f"][1, 1:]))


def test_cr_rdot_independent_of_com_velocity(checks):
    """C_r~ r' depends on (r, r') only: a different p_dot (hence p_c') at fixed r' leaves it unchanged."""
    _, r, _ = checks
    assert np.min(np.max(np.abs(r["com_velocity"] - r["com_velocity_other"]), axis=1)) > 0.1  # p_c' changed
    assert np.max(np.abs(r["Cr_rdot"])) > 1e-2
    assert_close(r["Cr_rdot_other"], r["Cr_rdot"], 1e-12)


# --------------------------------------------------------------------------- energy


def rk4_energy(model, params, x0, dt, steps):
    """Classical RK4 on x = [q; qd] with u = 0, Delta = 0 (lax.scan; the four stages are an
    inner scan so forward_dynamics is compiled once); returns E and the pitch at every step."""
    n_dof = model.n_dof
    zero_u = jnp.zeros(model.n_inputs, x0.dtype)

    def f(x):
        return jnp.concatenate([x[n_dof:], forward_dynamics(model, params, x[:n_dof], x[n_dof:], zero_u)])

    stage_in = jnp.array([0.5, 0.5, 1.0, 0.0]) * dt  # next stage's input: x + stage_in * k
    weight = jnp.array([1.0, 2.0, 2.0, 1.0]) * dt / 6.0

    def step(x, _):
        def stage(carry, coeff):
            y, acc = carry
            k = f(y)
            return (x + coeff[0] * k, acc + coeff[1] * k), None

        (_, acc), _ = jax.lax.scan(stage, (x, jnp.zeros_like(x)), jnp.stack([stage_in, weight], axis=1))
        return x + acc, x + acc

    _, xs = jax.lax.scan(step, x0, None, length=steps)
    E = jax.vmap(lambda x: energy(model, params, x[:n_dof], x[n_dof:]))(xs)
    K = jax.vmap(lambda x: 0.5 * x[n_dof:] @ mass_matrix(model, params, x[:n_dof]) @ x[n_dof:])(xs)
    return E, K, xs


@pytest.mark.parametrize(
    "name, gravity",
    # Without an arm gravity does not couple to the rotation, so no_arm needs no second case.
    [("paper", True), ("arm3", True), ("no_arm", True), ("arm3", False)],
    ids=["paper-gravity", "arm3-gravity", "no_arm-gravity", "arm3-no_gravity"],
)
def test_energy_conserved_rk4(name, gravity, request):
    """2 s of free motion (no thrust, torques or disturbance), dt = 1 ms: E = T + V stays constant."""
    model, params = request.getfixturevalue(name)
    if not gravity:
        model = dataclasses.replace(model, gravity=0.0)
    rng = np.random.default_rng(11)
    n = model.n_joints
    x0 = jnp.asarray(
        np.concatenate(
            [
                [0.1, -0.2, 0.3, 0.3, -0.25, 0.7],
                rng.uniform(-1.5, 1.5, n),
                [0.5, -0.3, 2.0, 0.6, -0.4, 0.5],
                rng.uniform(-6.0, 6.0, n),  # brisk: a 1 % error in C qd drifts E by > 1e-7
            ]
        )
    )
    E0 = float(energy(model, params, x0[: model.n_dof], x0[model.n_dof :]))
    E, K, xs = jax.jit(rk4_energy, static_argnums=(0, 3, 4))(model, params, x0, 1e-3, 2000)
    E, K, xs = np.asarray(E), np.asarray(K), np.asarray(xs)
    assert np.all(np.isfinite(xs))
    assert np.all(np.abs(xs[:, 4]) < 1.3), "pitch came near pi/2, where Euler angles are singular"
    if n:
        joint_rates = xs[:, model.n_dof + 6 :]
        assert np.max(np.ptp(joint_rates, axis=0)) > 0.1  # the arm's motion was not trivial
    drift = np.max(np.abs(E - E0)) / max(abs(E0), np.max(K))
    assert drift <= 1e-8, f"relative energy drift {drift:.2e}"
    if gravity:
        # Free fall: kinetic energy grew by about m_L g^2 t^2 / 2 -- gravity was in play.
        assert K[-1] - K[0] > 0.5 * float(params.total_mass) * model.gravity**2 * 2.0**2 / 2


# --------------------------------------------------------------------------- dtypes and batching


@pytest.fixture(scope="module")
def fd_batch():
    """forward_dynamics vmapped over states, jitted with the model static and params traced."""

    def fn(model, params, q, qd, u, delta):
        return jax.vmap(lambda *a: forward_dynamics(model, params, *a))(q, qd, u, delta)

    return jax.jit(fn, static_argnums=0)


def test_float32(checks, fd_batch):
    """float32 in, float32 out (x64 is on globally, so everything is cast explicitly)."""
    _, r, (model, params, q, qd, u, delta) = checks
    p32 = params.astype(jnp.float32)
    f32 = [np.asarray(x, np.float32) for x in (q, qd, u, delta)]
    out = fd_batch(model, p32, *f32)
    assert out.dtype == jnp.float32
    out = np.asarray(out, np.float64)
    assert np.all(np.isfinite(out))
    ref = r["qdd"]
    for k in range(ref.shape[0]):
        np.testing.assert_allclose(out[k], ref[k], rtol=1e-3, atol=1e-3 * np.max(np.abs(ref[k])))
    # The other entry points keep float32 too (traced only, no compile).
    q32, qd32, u32, d32 = (jnp.asarray(x[0]) for x in f32)
    assert jax.eval_shape(lambda: mass_matrix(model, p32, q32)).dtype == jnp.float32
    assert jax.eval_shape(lambda: energy(model, p32, q32, qd32)).dtype == jnp.float32
    form = jax.eval_shape(lambda: decoupled_form(model, p32, q32, qd32))
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(form))
    acc = jax.eval_shape(lambda: decoupled_accelerations(model, p32, q32, qd32, u32, d32))
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(acc))


def test_vmap_over_params(arm3, sample_states):
    """A batch of parameter sets (scaled masses, inertias, CoMs) through vmap equals a loop."""
    model, params = arm3
    q, qd, u, delta = (x[0] for x in sample_states(model, params, np.random.default_rng(18), 1))
    rng = np.random.default_rng(19)
    batch = []
    for _ in range(8):
        s = rng.uniform(0.7, 1.3, 5)
        batch.append(
            params._replace(
                base_mass=params.base_mass * s[0],
                link_mass=params.link_mass * s[1],
                link_inertia=params.link_inertia * s[2],
                base_inertia=params.base_inertia * s[3],
                link_com=params.link_com * s[4],
            )
        )
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *batch)
    fd = jax.jit(lambda p: forward_dynamics(model, p, q, qd, u, delta))
    batched = np.asarray(jax.jit(jax.vmap(fd))(stacked))
    looped = np.stack([np.asarray(fd(p)) for p in batch])
    assert_close(batched, looped, 1e-12)
    assert np.max(np.abs(looped - looped[0])) > 1e-2 * np.max(np.abs(looped))  # the params mattered
