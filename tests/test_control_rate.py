"""The control-rate check (rise_jax.analysis.control_rate) and the tuner's restoration of it.

The case is the paper's arm with the shipped hand-tuned RISE gains on a plant whose last
link is 30 % lighter than nominal: its (K_f + rho_f) on the last joint, a torque per rad/s
not scaled by the nominal inertia, gives c > 2 there, and the rollout chatters at the
control rate. Table I's gains keep c < 1 on the same plant.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.analysis.control_rate import CONTROL_RATE_LIMIT, coordinate_names, make_rate_factors, rate_excess
from rise_jax.physics.dynamics import mass_matrix
from rise_jax.controllers.gains import default_gains, load_gains
from rise_jax.scenarios.references import Scenario, paper_scenario
from rise_jax.scenarios.scenario_family import default_family
from rise_jax.loop.rollout import SimSettings, initial_state, make_rollout
from rise_jax.batch.uncertainty import UncertaintySpec
from tuning.loss import LossConfig
from tuning.optimize import Problem, TuneConfig, Tuner, moved_gains, restore_control_rate
from tuning.parametrize import GainParametrization

HAND = "rise_jax/data/gains/rise_hand_tuned.json"
SETTINGS = SimSettings(duration=0.3, saturate=True, record=True)
LAST_JOINT = 7  # coordinate index: x, y, z, roll, pitch, yaw, joint1, joint2
LANES = 16  # the batch of check-gains' and test_tuned_gains' control-rate program (see ``case``)


def _lanes(tree):
    """``tree`` in every lane of a LANES batch, strongly typed (as sampled draws are)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.asarray(x).dtype), (LANES, *jnp.shape(x))), tree)


@pytest.fixture(scope="module")
def case():
    model, nominal = rise_jax.paper_model()
    light = nominal._replace(link_mass=nominal.link_mass.at[1].multiply(0.7))
    hand = {k: jnp.asarray(v) for k, v in load_gains(HAND, model.n_joints, "rise", warn=False)[1].items()}
    table = {k: jnp.asarray(v) for k, v in default_gains("rise").items()}
    # The factors of one plant, computed by the program check-gains and test_tuned_gains run on
    # 16 draws of this arm (Table I's controller settings, the 1 ms period; saturation and
    # duration do not enter it): the plant fills every lane, so the suite compiles it once.
    axes = (0, None, None, Scenario(reference=None, disturbance=0))
    batched = jax.jit(jax.vmap(make_rate_factors(model, "rise", SETTINGS), in_axes=axes))

    def factors(true_params, nominal, gains, scenario):
        lanes = scenario._replace(disturbance=_lanes(scenario.disturbance))
        return batched(_lanes(true_params), nominal, gains, lanes)[0]

    return model, nominal, light, hand, table, factors, paper_scenario(2)


def test_factor_is_period_times_gain_over_inertia(case):
    """d c_j / d K_f,j = h (M^-1)_jj of the TRUE plant at the initial pose: the RISE term
    (K + rho) e2 puts K_f,j directly on the joint torque (eq. (12)), and B's joint rows are I."""
    model, nominal, light, hand, _, factors, scenario = case
    low, high = dict(hand), dict(hand)
    low["K_f"], high["K_f"] = hand["K_f"].at[5].set(0.2), hand["K_f"].at[5].set(0.7)
    c_low, c_high = factors(light, nominal, low, scenario), factors(light, nominal, high, scenario)
    q0, _ = initial_state(model, light, scenario)
    inverse_mass = np.linalg.inv(np.asarray(mass_matrix(model, light, q0)))
    expected = SETTINGS.control_period * inverse_mass[LAST_JOINT, LAST_JOINT]
    assert float(c_high[LAST_JOINT] - c_low[LAST_JOINT]) / 0.5 == pytest.approx(expected, rel=1e-9)
    # ... and only that coordinate's factor depends on that gain.
    others = np.delete(np.asarray(c_high - c_low), LAST_JOINT)
    assert np.max(np.abs(others)) < 1e-3 * float(c_high[LAST_JOINT] - c_low[LAST_JOINT])


def test_factor_above_two_is_a_chattering_rollout(case):
    """The factor predicts what the rollout does: above 2 the last joint's rate reverses
    direction almost every control step (a Nyquist-rate oscillation); Table I's (c < 1) does not."""
    model, nominal, light, hand, table, factors, scenario = case
    c_hand, c_table = factors(light, nominal, hand, scenario), factors(light, nominal, table, scenario)
    assert float(c_hand[LAST_JOINT]) > 2.0 and float(jnp.max(c_table)) < CONTROL_RATE_LIMIT
    rollout = jax.jit(make_rollout(model, "rise", SETTINGS))

    def reversals(gains):
        qd = np.asarray(rollout(light, nominal, gains, scenario).trajectory.qd)[:, LAST_JOINT]
        step = np.diff(qd)
        return float(np.mean(step[1:] * step[:-1] < 0))

    assert reversals(hand) > 0.9
    assert reversals(table) < 0.2


def test_rate_excess_is_zero_inside_and_smooth_outside():
    c = jnp.asarray([0.5, 1.0, 1.5, 3.0])
    assert float(rate_excess(c[:2])) == 0.0
    assert float(rate_excess(c)) == pytest.approx(0.25 + 4.0)
    assert coordinate_names(2)[-1] == "joint2"


def test_restoration_moves_only_the_gains_acting_on_the_violated_coordinate(case, family_tuner):
    """From the hand gains on the family tuner's two training draws (its last joint's c > 2 on
    one of them): after restoration every training draw has c <= limit, the last joint's K_f moved down, and
    no gain of the u, attitude or first-joint channels moved. (The family tuner's control-rate
    program is the one the gradient test below restores with: one compile for both.)"""
    hand = case[3]
    tuner = family_tuner
    z0 = tuner.param.initial_z
    assert float(jnp.max(tuner.control_rate(z0, 0)[0])) > CONTROL_RATE_LIMIT
    z, steps, met = restore_control_rate(tuner, z0, 0)
    assert 0 < steps < 20 and met
    assert float(jnp.max(tuner.control_rate(z, 0)[0])) <= CONTROL_RATE_LIMIT
    # Least-norm: a gain moves in proportion to its effect on the violated factor, so the
    # u-channel and attitude gains (which reach the last joint only through the inertia
    # coupling) move by less than 1 %, while the last joint's K_f falls by more than half.
    moved = {line.split(" ")[0] for line in moved_gains(tuner.param, z0, z, rtol=1e-2)}
    assert moved <= {"K_f[5]", "K_fd[5]", "rho_f[0]"}, moved
    assert float(tuner.param.to_gains(z)["K_f"][5]) < 0.5 * float(hand["K_f"][5])
    again, none, met = restore_control_rate(tuner, z, 0)
    assert none == 0 and met and np.array_equal(np.asarray(again), np.asarray(z))


def test_loss_config_checks_the_rate_settings():
    with pytest.raises(ValueError, match="rate_limit"):
        LossConfig(rate_limit=2.5)
    with pytest.raises(ValueError, match="rate_weight"):
        LossConfig(rate_weight=-1.0)


@pytest.fixture(scope="module")
def family_tuner(case):
    """2 draws of the default scenario family (per-body +-30 % plants, sampled trajectories), 0.3 s."""
    model, nominal, _, hand, _, _, scenario = case
    hand_np = {k: np.asarray(v) for k, v in hand.items()}
    problem = Problem(model, nominal, scenario, "rise", hand_np, SimSettings(duration=0.3, saturate=True),
                      UncertaintySpec(), LossConfig(), family=default_family(model.n_joints))  # fmt: skip
    return Tuner(problem, TuneConfig(draws=2, heldout_draws=1), GainParametrization("rise", hand_np))


def test_gradient_on_a_family_draw_matches_finite_differences(family_tuner):
    """d(batch loss)/dz after restoration (smooth sign, f64): central differences to 1e-5 relative."""
    tuner = family_tuner
    z = restore_control_rate(tuner, tuner.param.initial_z, 0).z
    loss, grad, info = tuner.loss_and_grad(z, 0)
    assert bool(jnp.all(info.ok)) and bool(jnp.all(info.used))
    value = lambda zz: float(tuner.loss_and_grad(zz, 0)[0])  # noqa: E731
    for i in np.argsort(-np.abs(np.asarray(grad)))[:4]:  # the largest entries: the ones a step follows
        h = 1e-5
        fd = (value(z.at[i].add(h)) - value(z.at[i].add(-h))) / (2 * h)
        assert abs(float(grad[i]) - fd) <= 1e-5 * max(abs(fd), 1e-12), (i, float(grad[i]), fd)


def test_restoration_removes_the_exploding_gradient(case, family_tuner):
    """On two light-last-link plants, 0.3 s: the hand gains' gradient is over 1e4 x the restored one's."""
    model, nominal, light, hand, _, _, scenario = case
    tuner = family_tuner
    draws, keys, family_scenario = tuner.training_draws(0)
    # Stacked with the draws' own (strong) dtypes: the nominal's weakly typed base mass would
    # otherwise give the loss another signature, and it would compile a second time.
    params = jax.tree.map(lambda x, drawn: jnp.stack([x, x]).astype(drawn.dtype), light, draws.params)
    z0 = tuner.param.initial_z
    z = restore_control_rate(tuner, z0, 0).z
    norms = [float(jnp.linalg.norm(tuner.batch_loss(zz, params, draws.disturbance, keys, 0, family_scenario)[1]))
             for zz in (z0, z)]  # fmt: skip
    assert np.isfinite(norms[1]) and norms[0] > 1e4 * norms[1], norms
