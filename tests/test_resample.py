"""Dense, rounded samples: refused as they are, fitted by least squares onto knots with
``resample``; the fit stays within its tolerance of every sample, and its derivatives are
the signal's, not the rounding noise's."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.scenarios.resample import MIN_WINDOW_SAMPLES, least_squares_knots
from rise_jax.scenarios.scenario_file import parse_scenario
from rise_jax.scenarios.splines import interpolating_spline

W = math.pi / 5


def _logged(path, rows=200_001, span=1.0, digits=9, fast=0.0):
    """joint1 = 0.5 sin(w t) (+ fast wiggle), sampled every span / (rows - 1) s, values rounded."""
    t = np.linspace(0.0, span, rows)
    y = 0.5 * np.sin(W * t) + fast * np.sin(60.0 * t)
    path.write_text("t,value\n" + "\n".join(f"{a:.9f},{b:.{digits}f}" for a, b in zip(t, y)) + "\n")
    return t, y


def _scenario(tmp_path, **channel):
    doc = {"duration": 1.0, "reference": {"joint1": {"csv": "logged.csv", **channel}}}
    return parse_scenario(doc, 2, source=str(tmp_path / "s.toml"), base_dir=tmp_path)


def test_dense_samples_are_refused_without_resample(tmp_path):
    _logged(tmp_path / "logged.csv")
    with pytest.raises(ValueError) as info:
        _scenario(tmp_path)
    message = str(info.value)
    assert "reference.joint1" in message and "5e-06 s apart" in message and "resample" in message


def test_resample_follows_the_signal_not_the_rounding(tmp_path):
    """2e5 samples 5 us apart, rounded to 9 digits: the fit's acceleration is the signal's.

    The signal still moves at the first sample (0.31 rad/s), and the clamped spline comes
    to rest there, so the fit misses the first samples by about v h = 3 mrad (1.08e-3 at
    t = 5 ms): the tolerance admits that, and the values inside are checked far tighter."""
    _logged(tmp_path / "logged.csv")
    scenario, _ = _scenario(tmp_path, resample=0.01, tolerance=2e-3)
    reference = scenario.reference
    times = jnp.linspace(0.25, 0.75, 33)  # clear of the clamped ends, whose bend decays over a few knots
    value, _, acceleration = jax.vmap(lambda s: reference.derivatives(s, order=2))(times)
    np.testing.assert_allclose(np.asarray(value)[:, 4], 0.5 * np.sin(W * np.asarray(times)), atol=1e-8)
    exact = -0.5 * W**2 * np.sin(W * np.asarray(times))
    fitted_error = np.max(np.abs(np.asarray(acceleration)[:, 4] - exact))
    assert fitted_error < 5e-5  # rad/s^2, against a peak of 0.09
    # The same samples interpolated as they are (a 20 ms slice): the rounding noise's acceleration.
    t, y = np.loadtxt(tmp_path / "logged.csv", delimiter=",", skiprows=1, max_rows=4001).T
    raw = interpolating_spline([(t, y)])
    inside = jnp.linspace(0.005, 0.015, 41)
    raw_acceleration = np.asarray(jax.vmap(lambda s: raw.derivatives(s, order=2)[2])(inside))[:, 0]
    assert np.max(np.abs(raw_acceleration + 0.5 * W**2 * np.sin(W * np.asarray(inside)))) > 1e3 * fitted_error


def test_a_fit_that_misses_a_sample_names_it(tmp_path):
    _logged(tmp_path / "logged.csv", rows=20_001, fast=0.01)
    with pytest.raises(ValueError) as info:
        _scenario(tmp_path, resample=0.2, tolerance=1e-6)
    message = str(info.value)
    assert "field 'tolerance'" in message and "misses the sample at t =" in message


@pytest.mark.parametrize(
    "channel, needle",
    [
        ({"resample": 0.01}, "field 'tolerance': missing"),
        ({"tolerance": 1e-6}, "add resample"),
        ({"resample": 2.0, "tolerance": 1e-6}, "longer than the samples' span"),
        ({"resample": 0.01, "tolerance": 0.0}, "must be > 0"),
        ({"resample": -1.0, "tolerance": 1e-6}, "positive number of seconds"),
    ],
)
def test_bad_resample_options_name_the_field(tmp_path, channel, needle):
    _logged(tmp_path / "logged.csv", rows=2001)
    with pytest.raises(ValueError) as info:
        _scenario(tmp_path, **channel)
    assert needle in str(info.value) and "reference.joint1" in str(info.value)


def test_a_window_with_too_few_samples_is_named():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0])
    with pytest.raises(ValueError, match=f"at least {MIN_WINDOW_SAMPLES} needed"):
        least_squares_knots(t, np.sin(t), 0.05)


def test_the_knots_reproduce_a_cubic_exactly():
    t = np.linspace(0.0, 2.0, 4001)
    y = 1.0 - 2.0 * t + 0.5 * t**2 - 0.25 * t**3
    knots, values = least_squares_knots(t, y, 0.1)
    np.testing.assert_allclose(values, 1.0 - 2.0 * knots + 0.5 * knots**2 - 0.25 * knots**3, atol=1e-12)
    assert knots[0] == 0.0 and knots[-1] == 2.0
