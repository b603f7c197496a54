"""The loop's parts: the ideal profile gives the reference loop's bits; rotor lag and
instantaneous rotors against analytic and ideal references; realism profiles."""

import json
import math
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.batch.uncertainty import scale_params
from rise_jax.controllers import ControlSettings
from rise_jax.loop.actuators import Actuator, ActuatorParams, Setpoint
from rise_jax.loop.plant import make_plant_step
from rise_jax.loop.realism import IDEAL, PROFILES, Realism, load_realism, parse_realism, sample_realism
from rise_jax.loop.rollout import SimSettings, make_rollout
from rise_jax.robot.rotors import rotor_preset
from rise_jax.scenarios.references import paper_scenario

DATA = __import__("pathlib").Path(__file__).parent / "data"


@pytest.mark.parametrize("case", ["rise", "dob", "asmc"])
def test_ideal_profile_reproduces_the_reference_loop_bit_for_bit(paper, case):
    """tests/data/ideal_loop_reference.json holds the metrics (float.hex) of the paper's
    plant under three controllers (perfect sensing, the [T; tau] actuator, white noise and
    saturation in two cases); the ideal profile must give the same bits, with the shipped
    ideal.toml and with the built-in default alike, so no change to the loop's parts moves
    the ideal path's arithmetic unnoticed."""
    model, nominal = paper
    ref = json.loads((DATA / "ideal_loop_reference.json").read_text())[case]
    for realism in (IDEAL, load_realism("ideal")):
        settings = SimSettings(record=False, realism=realism, **ref["settings"])
        run = jax.jit(make_rollout(model, ref["controller"], settings))
        result = run(scale_params(nominal, 1.3), nominal, rise_jax.default_gains(ref["controller"], model, nominal),
                     paper_scenario(ref["scenario"], model.n_joints), key=jax.random.key(7))  # fmt: skip
        for field, values in ref["metrics"].items():
            got = [float(x).hex() for x in np.asarray(getattr(result.metrics, field), np.float64).ravel()]
            assert got == values, f"{case} {field} with {realism.source}"


def _hover_rotors(model, nominal, tau_up, tau_down, preset="quad_x"):
    rotors = rotor_preset(preset).with_time_constants(tau_up, tau_down)
    return rotors, Actuator(model, rotors)


def test_rotor_lag_step_response_is_the_analytic_first_order_response(no_arm):
    """A bare multirotor, level, all rotors stepped up and later down: the vertical velocity
    integrated by the plant equals the closed form of m v' = sum f(t) - m g with
    f(t) = f_sp + (f0 - f_sp) exp(-t / tau), tau_up on the rise, tau_down on the fall."""
    model, nominal = no_arm
    tau_up, tau_down, h = 0.02, 0.05, 1e-3
    rotors, actuator = _hover_rotors(model, nominal, tau_up, tau_down)
    params = actuator.default_params()
    mass, g, r = float(nominal.total_mass), model.gravity, rotors.count
    f0, high, low = mass * g / r, 1.3 * mass * g / r, 0.8 * mass * g / r
    plant = make_plant_step(model, h, 1)
    zero = lambda t: jnp.zeros(model.n_dof)  # noqa: E731

    @jax.jit
    def step(q, qd, state, sp, t):
        stage = lambda s, qq, vv: actuator.plant_input(params, state, sp, s, qq, vv)  # noqa: E731
        q, qd = plant(nominal, q, qd, stage, t, zero)
        return q, qd, actuator.advance(params, state, sp, h)

    q, qd = jnp.zeros(model.n_dof), jnp.zeros(model.n_dof)
    state = actuator.init(params, Setpoint(jnp.full(r, f0), jnp.zeros(0), jnp.zeros(4)))
    schedule = [(high, 100), (low, 150)]  # (per-rotor setpoint, periods)

    def analytic_velocity(t):
        """v_z(t) from the closed form, piece by piece."""
        v, f_start, start = 0.0, f0, 0.0
        for sp, periods in schedule:
            tau = tau_up if sp > f_start else tau_down
            span = min(t - start, periods * h)
            v += (r * sp - mass * g) * span / mass + r * (f_start - sp) * tau * (1 - math.exp(-span / tau)) / mass
            if t - start <= periods * h:
                return v
            f_start = sp + (f_start - sp) * math.exp(-periods * h / tau)
            start += periods * h
        return v

    k = 0
    errors = []
    for sp_value, periods in schedule:
        sp = Setpoint(jnp.full(r, sp_value), jnp.zeros(0), jnp.zeros(4))
        for _ in range(periods):
            q, qd, state = step(q, qd, state, sp, k * h)
            k += 1
            errors.append(abs(float(qd[2]) - analytic_velocity(k * h)))
    # What remains is RK4's quadrature of the exponential over a step, relative
    # (h / tau)^4 / 2880 = 2e-9 of the thrust step's impulse per step: ~1e-10 m/s in all.
    assert max(errors) < 1e-9, max(errors)
    # The thrust state itself: the exponential of the last piece.
    fall = low + (high + (f0 - high) * math.exp(-100 * h / tau_up) - low) * math.exp(-150 * h / tau_down)
    np.testing.assert_allclose(np.asarray(state.rotor_thrust), fall, rtol=1e-12)
    assert float(qd[2]) < analytic_velocity(100 * h)  # the fall did slow the climb


def test_instantaneous_rotors_equal_the_ideal_actuator_in_closed_loop(paper):
    """tau = 0: the rotor plant is the ideal one (the allocation reproduces a feasible
    command exactly); smooth sign, so rounding differences are not amplified."""
    model, nominal = paper
    control = ControlSettings(sign="smooth", sign_eps=0.05)
    base = SimSettings(duration=2.0, control=control)
    instant = Realism(name="instant", rotors="hex_x", time_constants=(0.0, 0.0))
    scenario = paper_scenario(2, model.n_joints)
    gains = rise_jax.default_gains("rise", model, nominal)
    true = scale_params(nominal, 1.3)
    ideal = jax.jit(make_rollout(model, "rise", base))(true, nominal, gains, scenario)
    # The rotor constants passed as arguments (they are traced): the instantaneous and the
    # lagging rotors below run one compiled rollout.
    rotors = jax.jit(make_rollout(model, "rise", base.replace(realism=instant)))
    rotor = rotors(true, nominal, gains, scenario, realism_params=instant.default_params(model))
    assert int(rotor.metrics.status) == 0
    assert float(jnp.max(rotor.metrics.max_undelivered_command)) < 1e-9  # every command was feasible
    for field in ("q", "qd"):
        diff = float(jnp.max(jnp.abs(getattr(ideal.trajectory, field) - getattr(rotor.trajectory, field))))
        assert diff < 1e-6, (field, diff)
    # and a lag that is visible, for contrast
    lag = replace(instant, time_constants=(0.03, 0.06)).default_params(model)
    np.testing.assert_array_equal(lag.actuator.rotor_time_constant_up, 0.03)
    np.testing.assert_array_equal(lag.actuator.rotor_time_constant_down, 0.06)
    slow = rotors(true, nominal, gains, scenario, realism_params=lag)
    assert rotors._cache_size() == 1
    assert float(jnp.max(jnp.abs(slow.trajectory.q - ideal.trajectory.q))) > 1e-4


@pytest.fixture(scope="module")
def short_flight(paper):
    """``short_flight(name) -> (profile, run)``: a shipped profile, loaded once, and its jitted
    0.3-s recorded RISE rollout; ``run(nominal, realism_params)`` flies the paper's plant on
    scenario 2 with the noise key 0 and the profile's numbers passed as arguments (traced,
    as a Monte Carlo draw's are). Shared by the profile test and the traced-actuator test,
    so the lab profile's rollout compiles once for both."""
    model, nominal = paper
    flights = {}

    def get(name):
        if name not in flights:
            realism = load_realism(name)
            rollout = jax.jit(make_rollout(model, "rise", SimSettings(duration=0.3, realism=realism, record=True)))
            args = (nominal, rise_jax.default_gains("rise", model, nominal), paper_scenario(2, model.n_joints))

            def run(true, realism_params, rollout=rollout, args=args):
                nom, gains, scenario = args
                return rollout(true, nom, gains, scenario, key=jax.random.key(0), realism_params=realism_params)

            run.rollout = rollout
            flights[name] = realism, run
        return flights[name]

    return get


@pytest.mark.parametrize("name", PROFILES)
def test_shipped_profiles_load_and_fly_a_short_rollout(paper, short_flight, name):
    model, nominal = paper
    realism, run = short_flight(name)
    assert realism.name == name
    result = run(nominal, realism.default_params(model))
    assert int(result.metrics.status) == 0
    rotors = realism.rotor_set(model)
    assert result.trajectory.rotor_thrust.shape[-1] == (0 if rotors is None else rotors.count)
    if name != "ideal":
        assert float(jnp.max(jnp.abs(result.trajectory.q_estimate - result.trajectory.q))) > 0  # it is estimated


def test_profile_numbers_are_drawn_per_draw_within_their_ranges(paper):
    model, nominal = paper
    lab = load_realism("lab")
    base = lab.default_params(model)
    # Jitted: one program instead of the vmapped draw's primitives compiled one by one.
    draws = jax.jit(jax.vmap(lambda k: sample_realism(lab, base, k)))(jax.random.split(jax.random.key(1), 400))
    up = np.asarray(draws.actuator.rotor_time_constant_up) / np.asarray(base.actuator.rotor_time_constant_up)
    assert 0.8 <= up.min() < 0.85 and 1.15 < up.max() <= 1.2
    noise = np.asarray(draws.sensor.position.noise) / float(base.sensor.position.noise)
    assert 0.75 <= noise.min() < 0.8 and 1.2 < noise.max() <= 1.25
    extra = np.asarray(draws.sensor.position.latency) - int(base.sensor.position.latency)
    assert set(extra.tolist()) == {0, 1}
    assert max(np.asarray(draws.sensor.joint.latency)) <= lab.sensor.max_latency


@pytest.mark.parametrize(
    "doc, message",
    [
        ({"sensor": {}}, "top level: field 'sensor': unknown key"),
        ({"actuator": {"rotors": "tri_y"}}, "field 'rotors': unknown rotor preset 'tri_y'"),
        ({"actuator": {"time_constant_up": 0.01, "time_constant_down": 0.01}}, "need rotors"),
        ({"actuator": {"rotors": "hex_x", "time_constant_up": -1.0, "time_constant_down": 0.0}}, "must be >= 0"),
        ({"sensors": {"gps": {"rate": 5.0}}}, "field 'gps': unknown channel"),
        ({"sensors": {"position": {"rate": 0.0}}}, "sensors.position: field 'rate': must be > 0 Hz"),
        ({"sensors": {"position": {"latency": 2.5}}}, "field 'latency': must be a whole number"),
        ({"sensors": {"joint": {"quantization_bits": 12, "quantization": 0.001}}}, "not both"),
        ({"sensors": {"position": {"noise": float("nan")}}}, "field 'noise': must be finite"),
        ({"estimator": {"kind": "kalman"}}, "an estimator needs sensors"),
        ({"sensors": {"position": {}}, "estimator": {"kind": "particle"}}, "estimator: field 'kind'"),
        ({"draws": {"noise": [2.0, 1.0]}}, "draws: field 'noise': need 0 <= lo <= hi"),
        ({"draws": {"motor_time_constant": 1.0}}, "must be < 1"),
    ],
)
def test_bad_profiles_are_one_line_errors(doc, message):
    with pytest.raises(ValueError, match=None) as info:
        parse_realism(doc, source="bad.toml")
    text = str(info.value)
    assert text.startswith("bad.toml: ") and message in text and "\n" not in text, text


def test_unknown_profile_name_says_what_exists():
    with pytest.raises(ValueError, match="use one of ideal, lab, harsh"):
        load_realism("lab2")


def test_actuator_params_are_traced_not_static(paper, short_flight):
    """Per-draw motor constants do not recompile: one program, two values, two answers.

    The lab profile's rollout of the profile test above (the same compiled program): its
    sensor noise is drawn from the same key in both runs, so the answers differ by the
    motor constants alone."""
    model, nominal = paper
    lab, run = short_flight("lab")
    base = lab.default_params(model)
    slow = base._replace(actuator=ActuatorParams(base.actuator.rotor_time_constant_up * 2,
                                                 base.actuator.rotor_time_constant_down * 2,
                                                 base.actuator.joint_time_constant))  # fmt: skip
    a = run(nominal, base).metrics.tracking_cost
    b = run(nominal, slow).metrics.tracking_cost
    assert run.rollout._cache_size() == 1 and float(a) != float(b)
