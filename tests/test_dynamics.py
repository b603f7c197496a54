"""Properties of the EoM (1) and of the CoM-decoupled form, Proposition 1 / eq. (3)-(5).

All in float64 (conftest enables x64) except where a test casts to float32 explicitly.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax import (
    decoupled_accelerations,
    decoupled_form,
    energy,
    forward_dynamics,
    gravity_vector,
    input_matrix,
    mass_matrix,
    split_disturbance,
    system_com,
)

ARMS = ["paper", "arm3"]
ALL = ["paper", "arm3", "no_arm"]


def model_of(request, name):
    return request.getfixturevalue(name)


def com_acceleration(model, params, q, qd, qdd):
    """p_c'' = J_c(q) qdd + (d/dt J_c) qd, by differentiating p_c(q) twice along the motion."""

    def com_velocity(x, xd):
        return jax.jvp(lambda y: system_com(model, params, y), (x,), (xd,))[1]

    return jax.jvp(com_velocity, (q, qd), (qd, qdd))[1]


def assert_close(a, b, rtol, scale=None):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b)) if scale is None else scale
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


# --------------------------------------------------------------------------- mass matrix


@pytest.mark.parametrize("name", ALL)
def test_mass_matrix_symmetric_positive_definite(name, request, sample_states):
    model, params = model_of(request, name)
    q, _, _, _ = sample_states(model, params, np.random.default_rng(10), 50)
    M = np.asarray(jax.jit(jax.vmap(lambda x: mass_matrix(model, params, x)))(q))
    for Mk in M:
        assert np.max(np.abs(Mk - Mk.T)) <= 1e-14 * np.max(np.abs(Mk))
        eig = np.linalg.eigvalsh(Mk)
        assert eig[0] > 1e-9 * eig[-1], eig
        np.linalg.cholesky(Mk)


# --------------------------------------------------------------------------- energy


def rk4_rollout(model, params, q0, qd0, dt, steps):
    """Classical RK4 on (q, qd) with u = 0, Delta = 0; returns the energy and pitch at every step."""
    zero_u = jnp.zeros(model.n_inputs, q0.dtype)

    def f(state):
        q, qd = state
        return qd, forward_dynamics(model, params, q, qd, zero_u)

    def step(state, _):
        k1 = f(state)
        k2 = f(jax.tree.map(lambda s, k: s + 0.5 * dt * k, state, k1))
        k3 = f(jax.tree.map(lambda s, k: s + 0.5 * dt * k, state, k2))
        k4 = f(jax.tree.map(lambda s, k: s + dt * k, state, k3))
        new = jax.tree.map(lambda s, a, b, c, d: s + dt / 6.0 * (a + 2 * b + 2 * c + d), state, k1, k2, k3, k4)
        q, qd = new
        kinetic = 0.5 * qd @ mass_matrix(model, params, q) @ qd
        return new, (energy(model, params, q, qd), kinetic, q[4])

    (qT, qdT), (E, K, pitch) = jax.lax.scan(step, (q0, qd0), None, length=steps)
    return E, K, pitch, qdT


@pytest.mark.parametrize("gravity", [True, False], ids=["gravity", "no_gravity"])
@pytest.mark.parametrize("name", ALL)
def test_energy_conserved_rk4(name, gravity, request):
    """2 s of free motion (no thrust, torques or disturbance): E = T + V stays constant."""
    model, params = model_of(request, name)
    if not gravity:
        model = dataclasses.replace(model, gravity=0.0)
    rng = np.random.default_rng(11)
    n = model.n_joints
    q0 = jnp.asarray(np.concatenate([[0.1, -0.2, 0.3], [0.3, -0.25, 0.7], rng.uniform(-1.5, 1.5, n)]))
    qd0 = jnp.asarray(np.concatenate([[0.5, -0.3, 2.0], [0.2, -0.15, 0.3], rng.uniform(-1.5, 1.5, n)]))
    E0 = float(energy(model, params, q0, qd0))
    E, K, pitch, qdT = jax.jit(rk4_rollout, static_argnums=(0, 4, 5))(model, params, q0, qd0, 1e-3, 2000)
    E, K, pitch = np.asarray(E), np.asarray(K), np.asarray(pitch)
    assert np.all(np.abs(pitch) < 1.3), "trajectory left the region where Euler angles are regular"
    if n:
        assert np.max(np.abs(np.asarray(qdT[6:] - qd0[6:]))) > 0.1  # the arm's motion was not trivial
    scale = max(abs(E0), np.max(K))
    drift = np.max(np.abs(E - E0)) / scale
    assert drift <= 1e-8, f"relative energy drift {drift:.2e}"
    if gravity:
        # Free fall: kinetic energy grew by roughly m_L g^2 t^2 / 2 -- gravity was in play.
        assert K[-1] - K[0] > 0.5 * float(params.total_mass) * model.gravity**2 * 2.0**2 / 2


@pytest.mark.parametrize("name", ALL)
def test_power_balance(name, request, sample_states):
    """dE/dt along (1) equals the power of the applied forces, qd . (B u + Delta)."""
    model, params = model_of(request, name)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(12), 50)

    def residual(q, qd, u, delta):
        qdd = forward_dynamics(model, params, q, qd, u, delta)
        _, E_dot = jax.jvp(lambda x, xd: energy(model, params, x, xd), (q, qd), (qd, qdd))
        power = qd @ (input_matrix(model, q) @ u + delta)
        return E_dot, power

    E_dot, power = jax.jit(jax.vmap(residual))(q, qd, u, delta)
    assert_close(E_dot, power, 1e-10)


@pytest.mark.parametrize("name", ALL)
def test_gravity_vector_is_gradient_of_potential(name, request, sample_states):
    model, params = model_of(request, name)
    q, _, _, _ = sample_states(model, params, np.random.default_rng(13), 30)
    zero = jnp.zeros(model.n_dof)

    def both(x):
        grad = jax.grad(lambda y: energy(model, params, y, zero))(x)
        return gravity_vector(model, params, x), grad

    G, grad = jax.jit(jax.vmap(both))(q)
    assert np.max(np.abs(G)) > 1.0
    assert_close(G, grad, 1e-12)


# --------------------------------------------------------------------------- Proposition 1


def decoupled_check(model, params, q, qd, u, delta):
    """Everything Proposition 1 / eq. (3)-(5) claims, evaluated at one state."""
    qdd = forward_dynamics(model, params, q, qd, u, delta)
    pc_dd = com_acceleration(model, params, q, qd, qdd)
    form = decoupled_form(model, params, q, qd)
    R = rise_jax.euler_zyx_matrix(q[3:6])
    b3 = jnp.array([0.0, 0.0, 1.0])
    m_L = params.total_mass
    T = u[0]

    eta_pc, eta_r = decoupled_accelerations(model, params, q, qd, u, delta)

    delta_t, delta_r = split_disturbance(form.S, delta)
    # (3b) with a given Delta_r: solve for r''.
    input_r = form.S.T @ R[:, 2] * T + form.Q_tilde @ u[1:]

    def r_acc(delta_r):
        return jnp.linalg.solve(form.M_r, input_r + delta_r - form.Cr_rdot)

    # (4b)/(5b) on q_f = [p_c,z; r]:  M_f q_f'' + C_f - Delta_f must equal the input term.
    qf_dd = jnp.concatenate([pc_dd[2:3], qdd[3:]])
    delta_f = jnp.concatenate([delta_t[2:3], delta_r])
    lhs_f = form.M_f @ qf_dd + form.C_f - delta_f
    vertical = R[2, 2]  # b3^T R b3
    u_bar = jnp.concatenate([(vertical * T)[None], u[1:]])
    B_printed = form.B_f.at[1:, 0].set(form.S.T @ R[:, 2])  # paper's text: S^T R b3, no division
    return dict(
        prop1_lhs=m_L * pc_dd + m_L * model.gravity * b3,
        prop1_rhs=R @ b3 * T + delta[:3],
        qdd=qdd,
        pc_dd=pc_dd,
        com_velocity_form=form.com_velocity,
        com_velocity=jax.jvp(lambda y: system_com(model, params, y), (q,), (qd,))[1],
        com_form=form.com,
        com=system_com(model, params, q),
        eta_pc=eta_pc,
        eta_r=eta_r,
        r_split=r_acc(delta_r),
        r_paper=r_acc(delta[3:]),  # paper's printed Delta_r = [0 I] Delta
        pc_paper=(R @ b3 * T + delta[:3] + form.S @ delta[3:]) / m_L - model.gravity * b3,  # Delta_t = [I S] Delta
        lhs_f=lhs_f,
        rhs_5b=form.B_f @ u_bar,
        rhs_5b_printed=B_printed @ u_bar,
        B_u_T=form.B_u * T + delta_t[:2],
        m_pc_xy=m_L * pc_dd[:2],
    )


@pytest.fixture(scope="module", params=ALL)
def decoupled_results(request, sample_states):
    model, params = request.getfixturevalue(request.param)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(14), 50)
    out = jax.jit(jax.vmap(lambda *a: decoupled_check(model, params, *a)))(q, qd, u, delta)
    return request.param, {k: np.asarray(v) for k, v in out.items()}, (q, qd, u, delta)


def test_proposition1_translational(decoupled_results):
    """(3a): m_L p_c'' + m_L g b3 = R b3 T + Delta_t with Delta_t = Delta[:3]."""
    _, r, _ = decoupled_results
    assert_close(r["prop1_lhs"], r["prop1_rhs"], 1e-11)


def test_com_and_com_velocity(decoupled_results):
    _, r, _ = decoupled_results
    assert_close(r["com_form"], r["com"], 1e-13)
    assert_close(r["com_velocity_form"], r["com_velocity"], 1e-12)


def test_eta_form_equals_q_form(decoupled_results):
    """decoupled_accelerations (eq. (3)) give the same motion as forward_dynamics (eq. (1))."""
    _, r, _ = decoupled_results
    assert_close(r["eta_pc"], r["pc_dd"], 1e-11)
    assert_close(r["eta_r"], r["qdd"][:, 3:], 1e-10)


def test_4a_horizontal(decoupled_results):
    """(4a): m_L p_c,xy'' = B_u T + Delta_t,xy."""
    _, r, _ = decoupled_results
    assert_close(r["m_pc_xy"], r["B_u_T"], 1e-11)


def test_disturbance_split(decoupled_results):
    """split_disturbance satisfies the EoM; the paper's printed split does not."""
    name, r, (q, qd, u, delta) = decoupled_results
    assert_close(r["r_split"], r["qdd"][:, 3:], 1e-10)
    if name == "no_arm":
        return  # S = 0 without an arm: both splits coincide
    scale = np.max(np.abs(r["qdd"][:, 3:]))
    assert np.max(np.abs(r["r_paper"] - r["qdd"][:, 3:])) > 1e-3 * scale
    # Delta_t = [I S] Delta is off by S Delta[3:] / m_L: small (Delta[3:] is small here) but
    # 1e5 times the tolerance the correct split meets.
    assert np.max(np.abs(r["pc_paper"] - r["pc_dd"])) > 1e-6 * np.max(np.abs(r["pc_dd"]))


def test_5b_input_matrix(decoupled_results):
    """(5b) with B_f acting on u_bar = [b3^T R b3 T; tau] equals (4b) / the EoM; the printed B_f does not."""
    name, r, (q, qd, u, delta) = decoupled_results
    assert_close(r["rhs_5b"], r["lhs_f"], 1e-10)
    if name == "no_arm":
        return  # S = 0: the lower-left block vanishes either way
    # States are tilted (roll/pitch up to 1.3 rad): the printed form is off by S^T R b3 T (b3^T R b3 - 1)
    # in the rotational rows (the first row, m_L (p_c,z'' + g), is the same in both).
    scale = np.max(np.abs(r["lhs_f"][:, 1:]))
    err = np.max(np.abs(r["rhs_5b_printed"] - r["lhs_f"])[:, 1:], axis=1)
    assert np.max(err) > 1e-2 * scale
    assert np.median(err) > 1e-6 * scale


def test_5b_printed_form_agrees_when_level(paper):
    """Sanity for the test above: at zero roll/pitch b3^T R b3 = 1 and both forms agree."""
    model, params = paper
    q = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.4, 0.3, -0.5])
    qd = jnp.array([0.1, 0.2, -0.1, 0.3, -0.2, 0.1, 1.0, -0.5])
    u = jnp.array([30.0, 0.1, -0.2, 0.05, 0.3, -0.1])
    delta = jnp.array([0.5, -0.3, 1.0, 0.01, 0.02, -0.01, 0.03, 0.02])
    r = decoupled_check(model, params, q, qd, u, delta)
    assert_close(r["rhs_5b_printed"], r["lhs_f"], 1e-10)
    tilted = decoupled_check(model, params, q.at[3].set(0.5), qd, u, delta)
    assert_close(tilted["rhs_5b"], tilted["lhs_f"], 1e-10)
    err = np.max(np.abs(tilted["rhs_5b_printed"] - tilted["lhs_f"])[1:])
    assert err > 1e-2 * np.max(np.abs(tilted["lhs_f"][1:]))


@pytest.mark.parametrize("name", ARMS)
def test_cr_rdot_independent_of_com_velocity(name, request, sample_states):
    """C_r~ r' depends on (r, r') only: changing p_dot (hence p_c') at fixed r' leaves it unchanged."""
    model, params = model_of(request, name)
    q, qd, _, _ = sample_states(model, params, np.random.default_rng(15), 30)
    other = qd.copy()
    other[:, :3] = np.random.default_rng(16).normal(0.0, 3.0, (30, 3))

    def parts(q, qd):
        f = decoupled_form(model, params, q, qd)
        return f.Cr_rdot, f.com_velocity

    fn = jax.jit(jax.vmap(parts))
    c1, v1 = fn(q, qd)
    c2, v2 = fn(q, other)
    assert np.min(np.max(np.abs(v1 - v2), axis=1)) > 0.1  # p_c' did change
    assert np.max(np.abs(c1)) > 1e-2
    assert_close(c2, c1, 1e-12)


# --------------------------------------------------------------------------- dtypes and batching


@pytest.mark.parametrize("name", ALL)
def test_float32(name, request, sample_states):
    model, params = model_of(request, name)
    q, qd, u, delta = sample_states(model, params, np.random.default_rng(17), 20)
    fd = jax.jit(jax.vmap(lambda p, *a: forward_dynamics(model, p, *a), in_axes=(None, 0, 0, 0, 0)))
    ref = np.asarray(fd(params, q, qd, u, delta))
    f32 = [np.asarray(x, np.float32) for x in (q, qd, u, delta)]
    out = fd(params.astype(jnp.float32), *f32)
    assert out.dtype == jnp.float32
    out = np.asarray(out, np.float64)
    assert np.all(np.isfinite(out))
    for k in range(ref.shape[0]):
        np.testing.assert_allclose(out[k], ref[k], rtol=1e-3, atol=1e-3 * np.max(np.abs(ref[k])))
    # And the other functions keep float32 too.
    p32, q32, qd32 = params.astype(jnp.float32), jnp.asarray(f32[0][0]), jnp.asarray(f32[1][0])
    assert mass_matrix(model, p32, q32).dtype == jnp.float32
    assert decoupled_form(model, p32, q32, qd32).M_r.dtype == jnp.float32
    assert energy(model, p32, q32, qd32).dtype == jnp.float32


@pytest.mark.parametrize("name", ARMS)
def test_vmap_over_params(name, request, sample_states):
    """A batch of parameter sets (scaled masses, inertias, CoMs) through vmap equals a loop."""
    model, params = model_of(request, name)
    q, qd, u, delta = (x[0] for x in sample_states(model, params, np.random.default_rng(18), 1))
    rng = np.random.default_rng(19)
    batch = []
    for _ in range(8):
        s = rng.uniform(0.7, 1.3, 4)
        batch.append(
            params._replace(
                base_mass=params.base_mass * s[0],
                link_mass=params.link_mass * s[1],
                link_inertia=params.link_inertia * s[2],
                base_inertia=params.base_inertia * s[3],
                link_com=params.link_com * rng.uniform(0.8, 1.2),
            )
        )
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *batch)
    fd = jax.jit(lambda p: forward_dynamics(model, p, q, qd, u, delta))
    batched = np.asarray(jax.vmap(fd)(stacked))
    looped = np.stack([np.asarray(fd(p)) for p in batch])
    assert_close(batched, looped, 1e-12)
    assert np.max(np.abs(looped - looped[0])) > 1e-2 * np.max(np.abs(looped))  # the params mattered
