"""Theory check (rise_jax.analysis.theory): N_d of section IV-B, Lemma 2 / Theorem 2 conditions, check-gains CLI.

Every N_d evaluation uses one batch shape (1 draw x 5 times), so the suite compiles the
nested-jvp evaluator once (and the persistent cache keeps it across runs).
"""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.analysis.theory import check_conditions, desired_state, nd_for_draws
from rise_jax.batch.uncertainty import UncertaintySpec, sample_draws
from rise_jax.cli.main import main
from rise_jax.physics.decoupled import decoupled_form, split_disturbance
from rise_jax.scenarios.references import PAPER_OMEGA, paper_scenario, sinusoids

GRID = jnp.linspace(0.3, 14.1, 5)  # s, coarse and away from t = 0 (nothing special there)


def _draws(nominal, disturbance, spec):
    return sample_draws(jax.random.PRNGKey(3), nominal, disturbance, spec, jnp.arange(1))


def _constant_disturbance(n_joints):
    offsets = np.array([0.7, -0.4, 1.2, 0.05, -0.08, 0.03] + [0.02 * (i + 1) for i in range(n_joints)])
    return sinusoids([[]] * (6 + n_joints), offsets)


def test_nominal_without_disturbance_nd_is_zero(paper):
    model, nominal = paper
    scenario = paper_scenario(2, model.n_joints, disturbance=False)
    draws = _draws(nominal, scenario.disturbance, UncertaintySpec("scale", 0.0))
    n_d, n_d_dot = nd_for_draws(model, nominal, scenario.reference, draws, GRID)
    assert n_d.shape == (1, 5, 6 + model.n_joints)
    np.testing.assert_allclose(n_d, 0.0, atol=1e-12)
    np.testing.assert_allclose(n_d_dot, 0.0, atol=1e-12)


def test_constant_disturbance_no_model_error_gives_the_disturbance_term(paper):
    """N_d = -d/dt B_f,d^{-1} Delta_f (u rows: -Delta_u' = 0), Delta_f split with S(q_d(t))."""
    model, nominal = paper
    reference = paper_scenario(2, model.n_joints).reference
    disturbance = _constant_disturbance(model.n_joints)
    draws = _draws(nominal, disturbance, UncertaintySpec("scale", 0.0))
    n_d, _ = nd_for_draws(model, nominal, reference, draws, GRID)

    @jax.jit
    def by_hand(t):
        # The desired state (q, q') and -B_f^{-1} [Delta_t,3; S^T Delta_t + Delta_rot] written out.
        q, qd = jax.jvp(lambda s: desired_state(model, nominal, reference, s).q, (t,), (1.0,))
        form = decoupled_form(model, nominal, q, qd)
        delta_t, delta_r = split_disturbance(form.S, disturbance(t))
        lower = form.S.T @ form.thrust_direction / form.thrust_direction[2]
        rows = jnp.linalg.solve(form.Q_tilde, delta_r - lower * delta_t[2])
        return -jnp.concatenate([delta_t[2:], rows])

    h = 1e-3
    for k, t in enumerate(np.asarray(GRID)):
        fd = (-by_hand(t + 2 * h) + 8 * by_hand(t + h) - 8 * by_hand(t - h) + by_hand(t - 2 * h)) / (12 * h)
        np.testing.assert_allclose(n_d[0, k, :2], 0.0, atol=1e-12)  # -Delta_u' = 0
        np.testing.assert_allclose(n_d[0, k, 2], 0.0, atol=1e-12)  # z row of B_f^{-1} is [1, 0]
        np.testing.assert_allclose(n_d[0, k, 2:], fd, rtol=1e-7, atol=1e-10)
    assert np.abs(n_d[0, :, 3:]).max() > 1e-3  # the check is not vacuous


def test_xy_channel_matches_closed_form_with_third_derivative(paper):
    """x1.3 masses (CoM unchanged), paper disturbance: N_u = 0.3 m_L x_d''' - Delta_x' (q_d''', not q_d'')."""
    model, nominal = paper
    scenario = paper_scenario(2, model.n_joints)
    draws = _draws(nominal, scenario.disturbance, UncertaintySpec("scale", 0.3))
    n_d, n_d_dot = nd_for_draws(model, nominal, scenario.reference, draws, GRID)
    w, t = PAPER_OMEGA, np.asarray(GRID)
    dm = 0.3 * float(nominal.total_mass)
    # x_d = cos wt, y_d = sin wt; Delta_x = sin wt, Delta_y = cos wt.
    np.testing.assert_allclose(n_d[0, :, 0], dm * w**3 * np.sin(w * t) - w * np.cos(w * t), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(n_d[0, :, 1], -dm * w**3 * np.cos(w * t) + w * np.sin(w * t), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(n_d_dot[0, :, 0], dm * w**4 * np.cos(w * t) + w**2 * np.sin(w * t), rtol=1e-10)


def test_nd_dot_from_jvp_matches_central_difference(paper):
    """With per-body mass/inertia errors, CoM offsets (so d'' != 0) and the paper disturbance."""
    model, nominal = paper
    scenario = paper_scenario(2, model.n_joints)
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.02)
    draws = _draws(nominal, scenario.disturbance, spec)
    h = 1e-3
    for t0 in (2.1, 7.7):
        times = t0 + h * jnp.arange(-2.0, 3.0)
        n_d, n_d_dot = nd_for_draws(model, nominal, scenario.reference, draws, times)
        n_d = np.asarray(n_d[0])
        fd = (-n_d[4] + 8 * n_d[3] - 8 * n_d[1] + n_d[0]) / (12 * h)
        np.testing.assert_allclose(n_d_dot[0, 2], fd, rtol=1e-6, atol=1e-9)
        assert np.abs(n_d[2]).max() > 1e-2


def test_check_conditions_bound_and_flags():
    from rise_jax.controllers.gains import default_gains

    gains = default_gains("rise", 2)
    n_d = np.zeros((2, 3, 8))
    n_d_dot = np.zeros((2, 3, 8))
    n_d[1, 1, 0], n_d_dot[0, 2, 0] = 0.05, 0.6  # x: sup|N| from draw 1, sup|N'| from draw 0
    n_d[0, 0, 2] = 0.5  # z
    checks = check_conditions(gains, n_d, n_d_dot, 2)
    x, y, z, joint1 = checks[0], checks[1], checks[2], checks[6]
    assert (x.subsystem, x.channel, z.subsystem, z.channel, joint1.channel) == ("u", "x", "f", "z", "joint1")
    assert x.required_lambda3 == pytest.approx(0.6 / 3.0)  # per draw: max(0.05 + 0, 0 + 0.6 / 3)
    assert (x.sup_nd, x.sup_nd_dot, x.worst_draw) == (0.05, 0.6, 0)
    assert not x.lemma2 and x.margin == pytest.approx(0.1 - 0.2)
    assert y.lemma2 and y.passed  # zero N_d
    assert z.lemma2 and z.margin == pytest.approx(1.0 - 0.5)
    assert joint1.lemma2 and not joint1.theorem2 and joint1.positive and not joint1.passed  # Lambda_f2 = 0.1
    gains = dict(gains, K_f=gains["K_f"] * np.array([1, 1, 1, 1, 0, 1]))
    assert not check_conditions(gains, n_d, n_d_dot, 2)[6].positive


def _cli(argv):
    try:
        return main(["check-gains", *argv])
    except SystemExit as exc:  # argparse's own errors
        return exc.code


def test_cli_writes_check_json_and_plot(tmp_path, capsys):
    out = tmp_path / "check"
    # 16 draws, 0.04 s: the programs of the test below (the rate and loop checks are vmapped over
    # draws); the rate check's is also test_tuned_gains' and test_control_rate's (16 draws, Table I's
    # controller settings), the loop check's (one window at t = 0) test_sampled_loop's ideal plant's
    code = _cli(["--scenario", "2", "--duration", "0.04", "--time-step", "0.01", "--draws", "16", "--out", str(out)])
    assert code == 0
    doc = json.loads((out / "check.json").read_text())
    assert [c["channel"] for c in doc["channels"]] == ["x", "y", "z", "roll", "pitch", "yaw", "joint1", "joint2"]
    x = doc["channels"][0]
    assert x["lambda3"] == 0.1 and x["required_lambda3"] > x["lambda3"] and not x["lemma2"]
    assert math.isclose(x["margin"], x["lambda3"] - x["required_lambda3"])
    assert "u:x" in doc["failed"] and (out / "nd.png").stat().st_size > 0
    # Table I keeps every coordinate's control-rate factor inside the limit on the paper arm's draws.
    rate = doc["control_rate"]
    assert list(rate["max_factor_over_draws"]) == ["x", "y", "z", "roll", "pitch", "yaw", "joint1", "joint2"]
    assert rate["above_limit"] == [] and 0 < rate["max_factor_over_draws"]["joint2"] < 1
    printed = capsys.readouterr().out
    assert "required" in printed and "control rate (period 0.001 s)" in printed


def test_cli_flags_gains_that_chatter_at_the_control_rate(tmp_path, capsys):
    """The hand-tuned file's last-joint K_f gives c > 2 on the nominal plant's light draws."""
    out = tmp_path / "check"
    hand = Path(__file__).resolve().parents[1] / "rise_jax" / "data" / "gains" / "rise_hand_tuned.json"
    # 0.04 s at the default 0.01 s grid: the 5-time N_d program of the tests above
    argv = ["--gains", str(hand), "--duration", "0.04", "--draws", "16", "--out", str(out)]
    assert _cli(argv) == 0
    rate = json.loads((out / "check.json").read_text())["control_rate"]
    assert rate["above_limit"] == ["joint2"] and rate["max_factor_over_draws"]["joint2"] > 2
    assert "joint2      " in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["--draws", "0"],
        ["--gains", "no/such/gains.json"],
        ["--uncertainty", "1.5"],
        ["--distribution", "normal", "--uncertainty", "-0.2"],
        ["--scenario", "no/such/scenario.toml"],
        ["--time-step", "20"],
        ["--dt", "0.05", "--control-every", "3"],
    ],
)
def test_cli_bad_input_exits_2(tmp_path, capsys, argv):
    assert _cli([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rise-jax check-gains: error:") and "\n" not in err
    assert not (tmp_path / "x").exists()


def test_cli_argparse_error_exits_2(tmp_path):
    assert _cli(["--draws", "many", "--out", str(tmp_path)]) == 2
