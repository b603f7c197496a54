"""The three controllers' laws against a hand computation, and the sign switch.

Each controller (rise_jax.controllers.make_controller) is run for its init and two steps
at two hand-picked states; a numpy transcription of the equations -- the paper's (9),
(10), (12) for RISE, docs/theory.md's reconstructions for DOB and ASMC -- is run through
the same sequence and must give the same inputs. The hand version takes only the nominal
model's eq. (4)-(8) quantities (M_f, C_f, B_f, p_c, p_c'; Proposition 1, tested in
test_dynamics) from rise_jax; the reference (the paper's scenario 2), the command filter
(in closed form), eq. (9), the laws and their integrators are written out here.
"""

import math

import jax
import jax.extend as jex
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers import ControlSettings, make_controller, make_sign
from rise_jax.controllers.gains import GAIN_SPECS, default_gains
from rise_jax.physics.decoupled import decoupled_form
from rise_jax.scenarios.references import paper_scenario

DT = 2e-3  # s, control period
T0 = 0.3  # s
W = math.pi / 5  # rad/s of the paper's scenario 2


def scenario2(t):
    """(ref, ref', ref'') of scenario 2, channels [x, y, z, yaw, theta1, theta2], by hand."""
    c, s = math.cos(W * t), math.sin(W * t)
    a = math.pi / 4
    ref = np.array([c, s, 0.0, 0.0, a * c, a * s])
    ref_d = W * np.array([-s, c, 0.0, 0.0, -a * s, a * c])
    ref_dd = -(W**2) * np.array([c, s, 0.0, 0.0, a * c, a * s])
    return ref, ref_d, ref_dd


def filter_matrices(settings):
    """Exact ZOH discretisation of x1' = x2, x2' = -wn^2 (x1 - r) - 2 zeta wn x2 for the
    critically damped filter (zeta = 1, the default), in closed form:
    Phi = exp(-wn h) [[1 + wn h, h], [-wn^2 h, 1 - wn h]], and x* = [r; 0] is the fixed
    point, so x+ = Phi x + (I - Phi) [1; 0] r."""
    wn, h = settings.filter_wn, settings.dt
    assert settings.filter_zeta == 1.0
    phi = math.exp(-wn * h) * np.array([[1 + wn * h, h], [-(wn**2) * h, 1 - wn * h]])
    return phi, (np.eye(2) - phi)[:, 0]


def eq9(u_u, thrust_bar, yaw):
    """Desired roll and pitch from u_u = T_bar Psi Phi_d, Phi_d = [tan pitch; tan roll / cos pitch]."""
    c, s = math.cos(yaw), math.sin(yaw)
    pitch = math.atan((c * u_u[0] + s * u_u[1]) / thrust_bar)
    roll = math.atan(math.cos(pitch) * (s * u_u[0] - c * u_u[1]) / thrust_bar)
    return np.array([roll, pitch])


class Model:
    """The nominal model's eq. (4)-(8) quantities at (q, qd), as numpy."""

    def __init__(self, model, nominal, q, qd):
        f = jax.tree.map(np.asarray, decoupled_form(model, nominal, jnp.asarray(q), jnp.asarray(qd)))
        self.m = float(f.total_mass)
        self.q_u, self.qd_u = f.com[:2], f.com_velocity[:2]
        self.q_f = np.concatenate([f.com[2:], q[3:]])
        self.qd_f = np.concatenate([f.com_velocity[2:], qd[3:]])
        self.M_f, self.C_f, self.B_f = f.M_f, f.C_f, f.B_f
        self.R3 = f.thrust_direction  # R b3


# --------------------------------------------------------------------------- the laws


def rise_law(sub, g):
    """Eq. (10) + (12): u_n = f_hat + m_hat (q_d'' + K_d e1' + K_p e1) with m_hat = B^-1 M,
    f_hat = B^-1 C; u_r = (K + rho)(e2 - e2(0)) + int (K + rho) Lambda2 e2 + Lambda3 sgn(e2)."""
    K, rho = g[f"K_{sub}"], g[f"rho_{sub}"]
    Kp, Kd = g[f"K_{sub}p"], g[f"K_{sub}d"]
    L1, L2, L3 = g[f"Lambda_{sub}1"], g[f"Lambda_{sub}2"], g[f"Lambda_{sub}3"]

    def e2(e1, e1d):
        return e1d + L1 * e1

    def init(q, qd, e1, e1d):
        return {"e2_0": e2(e1, e1d), "integral": np.zeros_like(e1)}

    def force(state, q, e1, e1d, qdd_d, M, C):
        """(generalised force before B^-1, term added after B^-1)."""
        accel = qdd_d + Kd * e1d + Kp * e1
        return M @ accel + C, (K + rho) * (e2(e1, e1d) - state["e2_0"]) + state["integral"]

    def update(state, q, e1, e1d, applied, C):
        err = e2(e1, e1d)
        return dict(state, integral=state["integral"] + DT * ((K + rho) * L2 * err + L3 * np.sign(err)))

    return init, force, update


def dob_law(sub, g):
    """M (q_d'' + K_d e1' + K_p e1) + C - d_hat, d_hat = clip(M s^2 Q[q] + Q[C - tau_applied]),
    Q(s) = 1 / (eps^2 s^2 + 2 eps s + 1) advanced by semi-implicit Euler."""
    Kp, Kd, eps, limit = g[f"K_{sub}p"], g[f"K_{sub}d"], g[f"eps_{sub}"], g[f"limit_{sub}"]

    def init(q, qd, e1, e1d):
        return {"x": q - 2 * eps * qd, "xd": qd, "w": np.zeros_like(q), "wd": np.zeros_like(q)}

    def force(state, q, e1, e1d, qdd_d, M, C):
        s2q = (q - state["x"] - 2 * eps * state["xd"]) / eps**2
        d_hat = np.clip(M @ s2q + state["w"], -limit, limit)
        return M @ (qdd_d + Kd * e1d + Kp * e1) + C - d_hat, 0.0

    def update(state, q, e1, e1d, applied, C):
        def advance(x, xd, signal):
            xd = xd + DT * (signal - x - 2 * eps * xd) / eps**2
            return x + DT * xd, xd

        x, xd = advance(state["x"], state["xd"], q)
        w, wd = advance(state["w"], state["wd"], C - applied)
        return {"x": x, "xd": xd, "w": w, "wd": wd}

    return init, force, update


def asmc_law(sub, g):
    """e = q - q_d, s = e' + Lambda e: M (q_d'' - Lambda e') + C + Delta_hat - A s - K sgn(s),
    Delta_hat' = -Gamma s."""
    L, A, K, Gamma = g[f"Lambda_{sub}"], g[f"A_{sub}"], g[f"K_{sub}"], g[f"Gamma_{sub}"]

    def sliding(e1, e1d):
        return -e1d - L * e1

    def init(q, qd, e1, e1d):
        return {"delta": np.zeros_like(e1)}

    def force(state, q, e1, e1d, qdd_d, M, C):
        s = sliding(e1, e1d)
        return M @ (qdd_d + L * e1d) + C + state["delta"] - A * s - K * np.sign(s), 0.0

    def update(state, q, e1, e1d, applied, C):
        return {"delta": state["delta"] - DT * Gamma * sliding(e1, e1d)}

    return init, force, update


# --------------------------------------------------------------------------- the cascade by hand


class HandController:
    """Section III-A's cascade with one law per subsystem, written out in numpy."""

    def __init__(self, name, model, nominal, gains, settings, raw_attitude):
        self.model, self.nominal, self.raw = model, nominal, raw_attitude
        g = {k: np.asarray(v, np.float64) for k, v in gains.items()}
        make = {"rise": rise_law, "dob": dob_law, "asmc": asmc_law}[name]
        self.law_u, self.law_f = make("u", g), make("f", g)
        self.A, self.b = filter_matrices(settings)
        self.wn, self.zeta = settings.filter_wn, settings.filter_zeta

    def _channels(self, t, q, qd, att, att_d, att_dd):
        nm = Model(self.model, self.nominal, q, qd)
        ref, ref_d, ref_dd = scenario2(t)
        u = (ref[:2] - nm.q_u, ref_d[:2] - nm.qd_u, ref_dd[:2])
        qf_d = np.concatenate([ref[2:3], att, ref[3:]])
        f = (qf_d - nm.q_f, np.concatenate([ref_d[2:3], att_d, ref_d[3:]]) - nm.qd_f,
             np.concatenate([ref_dd[2:3], att_dd, ref_dd[3:]]))  # fmt: skip
        return nm, u, f, qf_d

    def _inputs(self, nm, state, u, f):
        force_u, extra_u = self.law_u[1](state["u"], nm.q_u, *u, nm.m * np.eye(2), np.zeros(2))
        u_u = force_u + extra_u  # B = I for q_u
        force_f, extra_f = self.law_f[1](state["f"], nm.q_f, *f, nm.M_f, nm.C_f)
        u_bar = np.linalg.solve(nm.B_f, force_f) + extra_f
        return u_u, u_bar

    def init(self, t, q, qd):
        zeros = np.zeros(2)
        nm, u, f, _ = self._channels(t, q, qd, zeros, zeros, zeros)
        provisional = {"u": self._init_u(nm, u), "f": self._init_f(nm, f)}
        u_u, u_bar = self._inputs(nm, provisional, u, f)
        att0 = eq9(u_u, u_bar[0], q[5])
        nm, u, f, _ = self._channels(t, q, qd, att0, zeros, zeros)
        return {"u": self._init_u(nm, u), "f": self._init_f(nm, f), "x1": att0, "x2": zeros}

    def _init_u(self, nm, u):
        return self.law_u[0](nm.q_u, nm.qd_u, *u[:2])

    def _init_f(self, nm, f):
        return self.law_f[0](nm.q_f, nm.qd_f, *f[:2])

    def step(self, state, t, q, qd):
        nm, u, f, _ = self._channels(t, q, qd, state["x1"], state["x2"], np.zeros(2))
        u_u, u_bar = self._inputs(nm, state, u, f)
        raw = eq9(u_u, u_bar[0], q[5])
        att_dd = -2 * self.zeta * self.wn * state["x2"] - self.wn**2 * (state["x1"] - raw)
        att = raw if self.raw else state["x1"]
        nm, u, f, qf_d = self._channels(t, q, qd, att, state["x2"], att_dd)
        u_u, u_bar = self._inputs(nm, state, u, f)
        thrust = u_bar[0] / nm.R3[2]
        applied_u, applied_f = nm.R3[:2] * thrust, nm.B_f @ u_bar
        x = self.A @ np.stack([state["x1"], state["x2"]]) + np.outer(self.b, raw)
        new = {
            "u": self.law_u[2](state["u"], nm.q_u, *u[:2], applied_u, np.zeros(2)),
            "f": self.law_f[2](state["f"], nm.q_f, *f[:2], applied_f, nm.C_f),
            "x1": x[0],
            "x2": x[1],
        }
        return np.concatenate([[thrust], u_bar[1:]]), new, qf_d


# --------------------------------------------------------------------------- tests


def _states():
    """Two measured states off the reference (tilted, yawed, moving), one control period apart."""
    rng = np.random.default_rng(3)
    ref, ref_d, _ = scenario2(T0)
    q0 = np.concatenate([ref[:3] + [0.02, -0.03, 0.01], [0.05, -0.04, 0.1], ref[4:] + [0.03, -0.05]])
    qd0 = np.concatenate([ref_d[:3] + [0.1, 0.05, -0.08], [0.2, -0.1, 0.05], ref_d[4:] + [0.1, -0.2]])
    qd1 = qd0 + rng.normal(0.0, 0.05, qd0.shape)
    q1 = q0 + DT * 0.5 * (qd0 + qd1)
    return (T0, q0, qd0), (T0 + DT, q1, qd1)


def _perturbed(gains, seed):
    """Every gain entry scaled by its own factor in [0.5, 1.5]: no two channels share a value."""
    rng = np.random.default_rng(seed)
    return {k: jnp.asarray(np.asarray(v) * rng.uniform(0.5, 1.5, np.shape(v))) for k, v in gains.items()}


@pytest.fixture(scope="module")
def paper():
    return rise_jax.paper_model()


@pytest.mark.parametrize("name, raw", [("rise", True), ("dob", True), ("asmc", False)])
def test_law_matches_hand_computation(paper, name, raw):
    """init + two steps: the inputs and desired attitudes of the hand cascade, to 1e-10.

    RISE and DOB track eq. (9)'s attitude itself, ASMC the command filter's output
    (ControlSettings.attitude_reference = "auto").
    """
    model, nominal = paper
    gains = _perturbed(default_gains(name), seed=len(name))
    settings = ControlSettings(dt=DT)
    ctrl = make_controller(name, model, settings)
    reference = paper_scenario(2).reference
    hand = HandController(name, model, nominal, gains, settings, raw_attitude=raw)
    (t0, q0, qd0), (t1, q1, qd1) = _states()

    state = jax.jit(ctrl.init)(gains, nominal, t0, jnp.asarray(q0), jnp.asarray(qd0), reference)
    h_state = hand.init(t0, q0, qd0)
    np.testing.assert_allclose(state.attitude, h_state["x1"], rtol=1e-10, atol=1e-14)
    step = jax.jit(ctrl.step)
    for k, (t, q, qd) in enumerate([(t0, q0, qd0), (t1, q1, qd1)]):
        u, state, log = step(gains, nominal, state, t, jnp.asarray(q), jnp.asarray(qd), reference)
        h_u, h_state, h_qf_d = hand.step(h_state, t, q, qd)
        np.testing.assert_allclose(u, h_u, rtol=1e-10, atol=1e-12, err_msg=f"{name} step {k}")
        np.testing.assert_allclose(log.q_f_desired, h_qf_d, rtol=1e-10, atol=1e-13, err_msg=f"{name} step {k}")
    # Not a trivial agreement: the hand inputs move with the law's own terms.
    assert np.all(np.abs(h_u[1:]) > 1e-4) and 0.0 < h_u[0] < 100.0


# --------------------------------------------------------------------------- the sign switch


def test_smooth_sign_tends_to_the_sign():
    """tanh(x / eps) -> sgn(x) as eps -> 0: the worst error outside |x| < 10 eps falls like
    2 exp(-20), and at x = 0 both are 0; "exact" is sgn itself."""
    x = jnp.asarray(np.concatenate([-np.logspace(-6, 1, 50), [0.0], np.logspace(-6, 1, 50)]))
    exact = make_sign(ControlSettings(sign="exact"))
    np.testing.assert_array_equal(exact(x), np.sign(np.asarray(x)))
    previous = np.inf
    for eps in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-7):
        smooth = np.asarray(make_sign(ControlSettings(sign="smooth", sign_eps=eps))(x))
        np.testing.assert_allclose(smooth, np.tanh(np.asarray(x) / eps), rtol=1e-15, atol=0)
        far = np.abs(np.asarray(x)) >= 10 * eps
        assert np.max(np.abs(smooth[far] - np.sign(np.asarray(x))[far])) <= 2 * math.exp(-20) + 1e-15
        error = np.max(np.abs(smooth - np.sign(np.asarray(x))))
        assert error <= previous
        previous = error
        assert smooth[50] == 0.0
    # At eps = 1e-7 every |x| >= 1e-5 (100 eps) gives sgn(x) to the last bit.
    np.testing.assert_array_equal(smooth[np.abs(np.asarray(x)) >= 1e-5], np.sign(np.asarray(x))[np.abs(np.asarray(x)) >= 1e-5])


def _primitives(jaxpr) -> set:
    """Names of the primitives with a floating-point result in a (closed) jaxpr, sub-jaxprs
    (scan, jit, cond, ...) included (integer ``sign`` comes from ``//`` on step counters)."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    names = set()
    for eqn in jaxpr.eqns:
        if any(jnp.issubdtype(getattr(v.aval, "dtype", jnp.int32), jnp.floating) for v in eqn.outvars):
            names.add(eqn.primitive.name)
        for value in eqn.params.values():
            for sub in value if isinstance(value, (list, tuple)) else [value]:
                if isinstance(sub, (jex.core.Jaxpr, jex.core.ClosedJaxpr)):
                    names |= _primitives(sub)
    return names


def _no_arm_gains():
    """Table I's RISE gains without the joint entries (a 0-joint model)."""
    spec = GAIN_SPECS["rise"]
    return {k: v[:4] if spec[k] == "f" else v for k, v in default_gains("rise").items()}


@pytest.fixture(scope="module")
def no_arm_problem(no_arm):
    """The tuner on a 0-joint model whose problem settings ask for the SMOOTH sign."""
    from rise_jax.loop.rollout import SimSettings
    from tuning.optimize import Problem, TuneConfig, Tuner
    from tuning.parametrize import GainParametrization

    model, nominal = no_arm
    gains = _no_arm_gains()
    smooth = SimSettings(duration=0.02, record=False, control=ControlSettings(sign="smooth", sign_eps=0.05))
    problem = Problem(model=model, nominal=nominal, scenario=paper_scenario(2, model.n_joints), controller="rise",
                      initial_gains=gains, settings=smooth)  # fmt: skip
    tuner = Tuner(problem, TuneConfig(draws=2, heldout_draws=2), GainParametrization("rise", gains))
    return problem, tuner, gains


def test_heldout_evaluation_uses_the_exact_sign(no_arm_problem):
    """Tuner.evaluate_fn (held-out reports, derivative-free costs) runs sgn, never tanh, even
    when the problem's settings ask for the smooth sign; the training loss runs tanh."""
    problem, tuner, gains = no_arm_problem
    draws, keys, _ = tuner.heldout
    args = (problem.nominal, draws.params, problem.scenario, draws.disturbance, keys)
    evaluation = _primitives(jax.make_jaxpr(tuner.evaluate_fn)(gains, *args))
    assert "sign" in evaluation and "tanh" not in evaluation
    training = _primitives(jax.make_jaxpr(tuner.train_fn(0))(tuner.param.initial_z, *args))
    assert "tanh" in training


def test_montecarlo_batch_runs_the_exact_sign_by_default(no_arm):
    """A Monte Carlo batch with default SimSettings runs sgn (ControlSettings' default), and
    the smooth sign only where the settings ask for it."""
    from rise_jax.batch.montecarlo import make_batch_rollout
    from rise_jax.batch.uncertainty import UncertaintySpec, make_batch_sampler
    from rise_jax.loop.rollout import SimSettings

    model, nominal = no_arm
    scenario = paper_scenario(2, model.n_joints)
    draws = make_batch_sampler(nominal, scenario.disturbance, UncertaintySpec())(jax.random.key(0), np.arange(2))
    gains = _no_arm_gains()
    assert SimSettings().control.sign == "exact"
    for sign, present, absent in (("exact", "sign", "tanh"), ("smooth", "tanh", "sign")):
        settings = SimSettings(duration=0.02, control=ControlSettings(sign=sign))
        runner = make_batch_rollout(model, "rise", settings if sign == "smooth" else SimSettings(duration=0.02))
        names = _primitives(jax.make_jaxpr(runner.jitted)(draws, nominal, gains, scenario.reference))
        assert present in names and absent not in names, sign
