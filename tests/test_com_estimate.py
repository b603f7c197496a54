"""The controllable error and the offset floor: p_hat_c is the nominal model's CoM at the
measured q; the metrics split the true-CoM error into p_hat_c - p_d and p_c - p_hat_c."""

import jax
import numpy as np
import pytest

from rise_jax.batch.uncertainty import UncertaintySpec, sample_draws
from rise_jax.controllers.gains import default_gains
from rise_jax.loop.metrics import rollout_dict
from rise_jax.loop.rollout import SimSettings, make_rollout
from rise_jax.physics.kinematics import system_com
from rise_jax.scenarios.references import paper_scenario
from tuning.loss import LossConfig, draw_cost

SETTINGS = SimSettings(duration=0.4, final_window=0.2)


@pytest.fixture(scope="module")
def per_body_run(paper):
    model, nominal = paper
    scenario = paper_scenario(2)
    draw = sample_draws(jax.random.PRNGKey(3), nominal, scenario.disturbance, UncertaintySpec("uniform", 0.3), np.arange(1))
    true = jax.tree.map(lambda x: x[0], draw.params)
    result = jax.jit(make_rollout(model, "rise", SETTINGS))(true, nominal, default_gains("rise"), scenario)
    return model, nominal, true, result


def test_estimate_is_the_nominal_com_at_the_measured_q(per_body_run):
    model, nominal, true, result = per_body_run
    traj = result.trajectory
    nominal_com = jax.vmap(lambda q: system_com(model, nominal, q))(traj.q)
    true_com = jax.vmap(lambda q: system_com(model, true, q))(traj.q)
    np.testing.assert_allclose(np.asarray(traj.com_estimate), np.asarray(nominal_com), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(traj.com), np.asarray(true_com), rtol=0, atol=1e-12)
    # A per-body draw moves the true CoM away from the estimate: the floor is not zero.
    assert np.min(np.linalg.norm(np.asarray(traj.com - traj.com_estimate), axis=1)) > 1e-4


def test_split_metrics_recomputed_from_the_trajectory(per_body_run):
    _, _, _, result = per_body_run
    traj, m = result.trajectory, result.metrics
    estimate_error = np.asarray(traj.com_estimate - traj.com_desired)
    offset = np.asarray(traj.com - traj.com_estimate)
    final = np.asarray(traj.t) >= SETTINGS.duration - SETTINGS.final_window - 0.5 * SETTINGS.control_period
    rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
    np.testing.assert_allclose(np.asarray(m.rms_com_estimate_error), rms(estimate_error), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m.final_rms_com_estimate_error), rms(estimate_error[final]), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m.final_rms_com_offset), rms(offset[final]), rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(m.integrated_squared_com_estimate_error),
        SETTINGS.control_period * np.sum(estimate_error**2, axis=0), rtol=1e-12,
    )  # fmt: skip
    doc = rollout_dict(m, SETTINGS)
    assert doc["final_rms_com_estimate_error_norm_m"] == pytest.approx(np.linalg.norm(rms(estimate_error[final])))
    assert doc["final_rms_com_offset_norm_m"] == pytest.approx(np.linalg.norm(rms(offset[final])))


def test_the_loss_scores_the_chosen_error(per_body_run):
    _, _, _, result = per_body_run
    m = result.metrics
    zero = dict(attitude_weight=0.0, joint_weight=0.0, effort_weight=0.0, margin_weight=0.0, failure_cost=0.0)
    estimate = float(draw_cost(m, LossConfig(**zero), 2))
    true = float(draw_cost(m, LossConfig(position_error="true", **zero), 2))
    assert estimate == pytest.approx(float(np.sum(m.integrated_squared_com_estimate_error)), rel=1e-12)
    assert true == pytest.approx(float(np.sum(m.integrated_squared_error[:3])), rel=1e-12)
    assert estimate != pytest.approx(true)
    with pytest.raises(ValueError, match="position_error"):
        LossConfig(position_error="base")
