"""Splines through data (rise_jax/scenarios/splines.py) and reference channels from waypoints or CSV.

The fit is checked against scipy's make_interp_spline (an independent implementation),
its derivatives against central differences, and a rollout tracks a waypoint reference.
"""

import functools
import shutil
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator, make_interp_spline

from rise_jax.controllers.gains import default_gains
from rise_jax.loop.rollout import OK, SimSettings, make_rollout
from rise_jax.scenarios.references import Reference, Sinusoids, sinusoids
from rise_jax.scenarios.scenario_file import load_scenario, parse_scenario
from rise_jax.scenarios.splines import (
    DEGREE,
    MONOTONE_SLOPE_LIMIT,
    Spline,
    fit_clamped,
    fit_shape_preserving,
    interpolating_spline,
    monotone_slopes,
)

DATA = Path(__file__).parent / "data"
RNG_TIMES = np.array([0.0, 0.3, 1.1, 1.5, 2.9, 3.2, 4.0])
RNG_VALUES = np.array([0.2, -0.4, 0.5, 0.1, 0.9, -0.3, 0.0])


def spline_of(t=RNG_TIMES, y=RNG_VALUES, degree=DEGREE) -> Spline:
    return interpolating_spline([(t, y)], degree)


@functools.partial(jax.jit, static_argnums=2)
def _evaluate(spline, times, order):
    return jnp.stack(jax.vmap(lambda s: jnp.stack(spline.derivatives(s, order)))(times))


def evaluate(spline, times, order):
    """(T, order + 1, C): derivatives 0..order at each time (one jitted, vmapped call)."""
    return np.asarray(_evaluate(spline, jnp.asarray(np.atleast_1d(times), jnp.float64), order))


def left_limit(t):
    return np.nextafter(t, -np.inf)


def inner_points(t, per_interval=3):
    """Times strictly inside every interval (away from the breakpoints)."""
    fractions = (np.arange(per_interval) + 0.5) / per_interval
    return np.concatenate([t[i] + fractions * (t[i + 1] - t[i]) for i in range(len(t) - 1)])


# ---------------------------------------------------------------- the spline itself


@pytest.mark.parametrize("degree", [3, 5, 7])
def test_same_spline_as_scipy(degree):
    """fit_clamped is make_interp_spline with derivatives 1..r = 0 at both ends."""
    r = (degree - 1) // 2
    clamp = [(j, 0.0) for j in range(1, r + 1)]
    rng = np.random.default_rng(degree)
    t = np.cumsum(rng.uniform(0.1, 1.5, 40))
    y = rng.normal(size=40)
    theirs = make_interp_spline(t, y, k=degree, bc_type=(clamp, clamp))
    times = np.append(np.linspace(t[0], t[-1], 301)[:-1], left_limit(t[-1]))
    mine = evaluate(spline_of(t, y, degree), times, degree - 1)[:, :, 0]
    for j in range(degree):
        want = theirs(times, nu=j)
        scale = max(1.0, np.abs(want).max())
        np.testing.assert_allclose(mine[:, j], want, rtol=0, atol=1e-10 * scale, err_msg=f"order {j}")


def test_derivatives_match_finite_differences():
    """Order j = central difference of order j - 1 (float64), every order up to the degree."""
    h = 1e-5
    s = inner_points(RNG_TIMES)
    exact, plus, minus = (evaluate(spline_of(), x, DEGREE)[:, :, 0] for x in (s, s + h, s - h))
    fd = (plus[:, :-1] - minus[:, :-1]) / (2 * h)
    scale = np.maximum(1.0, np.abs(exact[:, 1:]))
    relative = np.abs(fd - exact[:, 1:]) / scale
    assert relative.max() <= 1e-7, relative.max(axis=0)  # measured: 8e-9


def test_reproduces_a_clamped_degree_7_polynomial():
    """Samples of a polynomial of degree 7 with derivatives 1-3 zero at both ends give back
    that polynomial (it is itself such a spline, and the spline is unique)."""
    poly = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])  # rest-to-rest, 0 -> 1 on [0, 1]
    t = np.array([0.0, 0.15, 0.4, 0.5, 0.8, 1.0])
    times = np.linspace(0.0, 1.0, 41)[:-1]
    got = evaluate(spline_of(t, poly(t)), times, DEGREE)[:, :, 0]
    for j in range(DEGREE + 1):
        np.testing.assert_allclose(got[:, j], poly.deriv(j)(times), rtol=0, atol=1e-9 * 10**j, err_msg=f"order {j}")


def test_waypoints_are_hit_exactly():
    values = evaluate(spline_of(), RNG_TIMES, 0)[:, 0, 0]
    np.testing.assert_allclose(values, RNG_VALUES, rtol=0, atol=1e-12)


def test_derivatives_continuous_up_to_degree_minus_one():
    """At every interior breakpoint orders 0..6 agree from both sides; order 7 jumps."""
    knots = RNG_TIMES[1:-1]
    left = evaluate(spline_of(), left_limit(knots), DEGREE)[:, :, 0]
    right = evaluate(spline_of(), knots, DEGREE)[:, :, 0]
    scale = np.maximum(1.0, np.abs(right))
    jump = np.abs(left - right) / scale
    assert jump[:, :DEGREE].max() <= 1e-9, jump.max(axis=0)
    assert jump[:, DEGREE].max() > 1e-3, "order 7 is piecewise constant and should jump somewhere"


def test_clamped_ends_and_hold_outside():
    """Derivatives 1-3 vanish at both ends; outside, the end value is held, derivatives 0."""
    r = (DEGREE - 1) // 2
    ends = evaluate(spline_of(), [RNG_TIMES[0], left_limit(RNG_TIMES[-1])], DEGREE)[:, :, 0]
    np.testing.assert_allclose(ends[:, 0], RNG_VALUES[[0, -1]], rtol=0, atol=1e-12)
    assert np.abs(ends[:, 1 : r + 1]).max() <= 1e-9, ends[:, 1 : r + 1]
    assert np.abs(ends[:, r + 1 :]).max() > 1e-3  # not a degenerate spline
    outside = np.array([-1e9, -1.0, RNG_TIMES[-1], 4.5, 1e9])
    held = evaluate(spline_of(), outside, DEGREE)[:, :, 0]
    np.testing.assert_allclose(held[:, 0], RNG_VALUES[[0, 0, -1, -1, -1]], rtol=0, atol=1e-12)
    assert np.all(held[:, 1:] == 0.0)
    grads = jax.vmap(jax.grad(lambda s: spline_of()(s)[0]))(jnp.asarray(outside))
    assert np.all(np.asarray(grads) == 0.0)


def test_autodiff_along_t_gives_the_next_derivative():
    """The theory check differentiates derivatives(t, 2) by jvp: that must be order 3, 4, ..."""
    spline = spline_of()

    def order2(s):
        return spline.derivatives(s, 2)[2][0]

    def d3(s):
        return jax.jvp(order2, (s,), (jnp.ones_like(s),))[1]

    def d4(s):
        return jax.jvp(d3, (s,), (jnp.ones_like(s),))[1]

    times = np.concatenate([inner_points(RNG_TIMES, 2), RNG_TIMES[:-1]])  # breakpoints: from the right
    exact = evaluate(spline, times, 4)[:, :, 0]
    got = jax.jit(jax.vmap(lambda s: jnp.stack([jax.grad(lambda x: spline(x)[0])(s), d3(s), d4(s)])))(times)
    np.testing.assert_allclose(np.asarray(got), exact[:, [1, 3, 4]], rtol=1e-12, atol=1e-12)


def test_channels_with_different_times_share_one_table():
    """Each channel equals its own single-channel spline; a channel without data is zero."""
    a = (np.array([0.0, 1.0, 2.5]), np.array([1.0, 2.0, 0.5]))
    b = (np.array([0.5, 0.8, 1.7, 3.0, 3.5]), np.array([0.0, -1.0, 0.3, 0.3, 2.0]))
    both = interpolating_spline([a, None, b])
    assert both.coeffs.shape == (3, 7, DEGREE + 1)
    times = np.concatenate([np.linspace(-0.5, 4.0, 91), a[0], b[0], left_limit(a[0]), left_limit(b[0])])
    got = evaluate(both, times, 6)
    for c, data in ((0, a), (2, b)):
        want = evaluate(interpolating_spline([data]), times, 6)[:, :, 0]
        np.testing.assert_allclose(got[:, :, c], want, rtol=1e-10, atol=1e-10, err_msg=f"channel {c}")
    assert np.all(got[:, :, 1] == 0.0)
    np.testing.assert_allclose(evaluate(both, b[0], 0)[:, 0, 2], b[1], rtol=0, atol=1e-12)


def test_reference_is_the_sum_of_its_parts():
    waves = sinusoids([[(0.5, 2.0, 0.3)], []], offsets=[0.1, 0.0])
    data = interpolating_spline([None, (RNG_TIMES, RNG_VALUES)])
    ref = Reference(waves, data)
    times = np.array([0.0, 0.7, 3.3, 5.0])
    parts = [evaluate(x, times, 3) for x in (ref, waves, data)]
    np.testing.assert_array_equal(parts[0], parts[1] + parts[2])
    np.testing.assert_array_equal(np.asarray(ref(1.2)), np.asarray(ref.derivatives(1.2, 0)[0]))


def test_fit_rejects_bad_samples():
    with pytest.raises(ValueError, match="strictly increasing"):
        fit_clamped([0.0, 1.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="at least 2"):
        fit_clamped([0.0], [1.0])
    with pytest.raises(ValueError, match="odd"):
        fit_clamped([0.0, 1.0], [0.0, 1.0], degree=4)


# ---------------------------------------------------------------- shape-preserving options

SHAPED = ("stop", "monotone")
# Unevenly spaced waypoints (shortest interval 0.4 s, longest 3.2 s: ratio 8) on three axes.
UNEVEN_T = np.array([0.0, 0.4, 2.4, 2.8, 6.0])
UNEVEN_Y = np.array(
    [
        [0.0, 0.5, 0.6, 1.0, 1.2],
        [0.0, 0.3, -0.2, -0.2, 0.4],
        [1.0, 1.0, 0.2, 0.25, 0.25],
    ]
)


def uneven(interpolation):
    return interpolating_spline([(UNEVEN_T, y) for y in UNEVEN_Y], interpolation=interpolation)


def excursion(spline, t, y, per_interval=2001):
    """Largest distance (C,) of the spline outside [min, max] of each interval's two samples."""
    worst = np.zeros(y.shape[0])
    for i in range(len(t) - 1):
        times = np.linspace(t[i], t[i + 1], per_interval)
        values = evaluate(spline, times, 0)[:, 0, :].T  # (C, T)
        lo, hi = np.minimum(y[:, i], y[:, i + 1]), np.maximum(y[:, i], y[:, i + 1])
        out = np.maximum(values.max(axis=1) - hi, lo - values.min(axis=1))
        worst = np.maximum(worst, out)
    return worst


def test_overshoot_smooth_but_not_stop_or_monotone():
    """The "smooth" spline leaves the waypoints' range (the module docstring's example: a peak of 0.68
    near 2.9 s); "stop" and "monotone" stay within every pair of waypoints on every axis."""
    times = np.linspace(0.0, 5.0, 5001)
    doc = evaluate(spline_of(np.array([0.0, 2.0, 5.0]), np.array([0.0, 0.5, 0.5])), times, 0)[:, 0, 0]
    assert round(doc.max(), 2) == 0.68 and round(times[doc.argmax()], 1) == 2.9, (doc.max(), times[doc.argmax()])
    ratio = np.diff(UNEVEN_T).max() / np.diff(UNEVEN_T).min()
    assert ratio >= 5
    smooth = excursion(uneven("smooth"), UNEVEN_T, UNEVEN_Y)
    assert smooth.min() > 0.1, smooth  # every axis; measured: 4.2, 2.5, 0.26 past the range
    for option in SHAPED:
        worst = excursion(uneven(option), UNEVEN_T, UNEVEN_Y)
        assert worst.max() <= 1e-12, (option, worst)


def test_shape_preserving_hits_every_waypoint_and_is_c3():
    """Orders 0-3 agree from both sides of every sample, order 4 jumps; "stop" is at rest
    (orders 1-3 zero) at every sample, "monotone" has its PCHIP slope and orders 2-3 zero."""
    for option in SHAPED:
        spline = uneven(option)
        np.testing.assert_allclose(evaluate(spline, UNEVEN_T, 0)[:, 0].T, UNEVEN_Y, rtol=0, atol=1e-12)
        knots = UNEVEN_T[1:-1]
        left = evaluate(spline, left_limit(knots), 4)
        right = evaluate(spline, knots, 4)
        jump = np.abs(left - right) / np.maximum(1.0, np.abs(right))
        assert jump[:, :4].max() <= 1e-9, (option, jump.max(axis=(0, 2)))
        assert jump[:, 4].max() > 1e-2, option
        assert np.abs(right[:, 2:4]).max() <= 1e-9, option
        slopes = np.stack([monotone_slopes(UNEVEN_T, y) for y in UNEVEN_Y], axis=-1)[1:-1]
        want = np.zeros_like(slopes) if option == "stop" else slopes
        np.testing.assert_allclose(right[:, 1], want, rtol=0, atol=1e-12, err_msg=option)
        assert option == "stop" or np.abs(slopes).max() > 0.05  # "monotone" moves through samples
        ends = evaluate(spline, [UNEVEN_T[0], left_limit(UNEVEN_T[-1])], 3)
        assert np.abs(ends[:, 1:]).max() <= 1e-9, option  # clamped ends, like "smooth"


def test_monotone_slopes_are_pchip_limited():
    """Interior slopes are scipy's PchipInterpolator slopes, capped at M times the smaller
    adjacent secant; the cap is hit on some samples of this data and not on others."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.05, 2.0, 60))
    y = np.cumsum(rng.normal(size=60))
    pchip = PchipInterpolator(t, y)(t, nu=1)[1:-1]
    d = np.diff(y) / np.diff(t)
    cap = MONOTONE_SLOPE_LIMIT * np.minimum(np.abs(d[:-1]), np.abs(d[1:]))
    mine = monotone_slopes(t, y)
    np.testing.assert_allclose(mine[1:-1], np.sign(pchip) * np.minimum(np.abs(pchip), cap), rtol=1e-13, atol=1e-15)
    assert mine[0] == mine[-1] == 0.0
    capped = np.abs(pchip) > cap
    assert capped.any() and (~capped & (pchip != 0)).any()


def test_monotone_degree_7_bound():
    """The module docstring's proof: q = dp/ds / (h d) >= 0 on [0, 1] at the corners of
    [0, M]^2, with minimum M - (M - 1) 35/16 at (M, M); just above 35/19 it turns negative.
    Then random data: every interval of the fitted spline is monotone between its samples."""
    s = np.linspace(0.0, 1.0, 100001)
    g = lambda x: 1 + 3 * x + 6 * x**2 - 70 * x**3
    q = lambda a, b: 140 * (s * (1 - s)) ** 3 + a * (1 - s) ** 3 * g(s) + b * s**3 * g(1 - s)
    m = MONOTONE_SLOPE_LIMIT
    # q is the fitted polynomial's derivative: one interval with slopes a d, b d.
    _, coeffs = fit_shape_preserving([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], "monotone")
    derivative = np.polynomial.polynomial.polyder(coeffs[0])
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(s, derivative), q(0, 1), rtol=0, atol=1e-12)
    for a, b in ((0, 0), (m, 0), (0, m)):
        assert q(a, b).min() >= -1e-12, (a, b)
    np.testing.assert_allclose(q(m, m).min(), m - (m - 1) * 35 / 16, rtol=1e-9)  # 0.05
    assert q(35 / 19 + 1e-3, 35 / 19 + 1e-3).min() < 0
    rng = np.random.default_rng(11)
    for trial in range(20):
        t = np.cumsum(rng.choice([0.05, 0.3, 2.0], size=12))  # spacing ratios up to 40
        y = np.cumsum(rng.choice([0.0, 0.01, 1.0, -1.0], size=(3, 12)), axis=1)
        worst = excursion(interpolating_spline([(t, row) for row in y], interpolation="monotone"), t, y, 401)
        assert worst.max() <= 1e-12, (trial, worst)


@pytest.mark.parametrize("option", SHAPED)
def test_shape_preserving_derivatives_and_autodiff(option):
    """Order j = central difference of order j - 1; jax.grad of the value along t is the
    spline's own first derivative (inside intervals and, from the right, at samples)."""
    spline = uneven(option)
    h = 1e-5
    s = inner_points(UNEVEN_T)
    exact, plus, minus = (evaluate(spline, x, 4) for x in (s, s + h, s - h))
    fd = (plus[:, :-1] - minus[:, :-1]) / (2 * h)
    relative = np.abs(fd - exact[:, 1:]) / np.maximum(1.0, np.abs(exact[:, 1:]))
    assert relative.max() <= 1e-6, relative.max(axis=(0, 2))
    times = np.concatenate([s, UNEVEN_T[:-1]])
    grads = jax.jit(jax.vmap(jax.jacfwd(spline)))(jnp.asarray(times))
    rev = jax.jit(jax.vmap(lambda x: jax.grad(lambda u: spline(u)[1])(x)))(jnp.asarray(times))
    first = evaluate(spline, times, 1)[:, 1]
    np.testing.assert_allclose(np.asarray(grads), first, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(rev), first[:, 1], rtol=1e-12, atol=1e-12)


def test_options_share_one_table_and_smooth_is_unchanged():
    """Channels of different options in one Spline each equal their own fit; the default
    is "smooth", bit for bit; a bad option is a ValueError listing the allowed values."""
    a = (np.array([0.0, 1.0, 2.5]), np.array([1.0, 2.0, 0.5]))
    b = (np.array([0.5, 0.8, 1.7, 3.0, 3.5]), np.array([0.0, -1.0, 0.3, 0.3, 2.0]))
    options = ["stop", None, "monotone", "smooth"]
    mixed = interpolating_spline([a, None, b, b], interpolation=options)
    assert mixed.coeffs.shape == (4, 7, DEGREE + 1)
    times = np.concatenate([np.linspace(-0.5, 4.0, 91), a[0], b[0], left_limit(a[0]), left_limit(b[0])])
    got = evaluate(mixed, times, 3)
    for c, data, option in ((0, a, "stop"), (2, b, "monotone"), (3, b, "smooth")):
        want = evaluate(interpolating_spline([data], interpolation=option), times, 3)[:, :, 0]
        np.testing.assert_allclose(got[:, :, c], want, rtol=1e-10, atol=1e-10, err_msg=option)
    assert np.all(got[:, :, 1] == 0.0)
    for degree in (5, 7):
        default = interpolating_spline([a, b], degree)
        smooth = interpolating_spline([a, b], degree, interpolation="smooth")
        for x, y in zip(default, smooth):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert default.coeffs.shape[-1] == degree + 1
    assert interpolating_spline([a, b], 5, interpolation=["smooth", "stop"]).coeffs.shape[-1] == 8  # padded
    with pytest.raises(ValueError, match=r"unknown interpolation 'linear'; choose one of 'smooth', 'stop', 'monotone'"):
        interpolating_spline([a], interpolation="linear")
    with pytest.raises(ValueError, match="2 options for 1 channels"):
        interpolating_spline([a], interpolation=["stop", "stop"])


# ---------------------------------------------------------------- scenario files


def test_scenario_file_with_waypoints_and_csv():
    """x from waypoints, joint1 from the CSV beside the file, y a sinusoid, the rest zero."""
    scenario, duration = load_scenario(DATA / "waypoints_scenario.toml", n_joints=2)
    assert duration == 0.1
    ref = scenario.reference
    assert isinstance(ref, Reference) and isinstance(scenario.disturbance, Sinusoids)
    with open(DATA / "waypoints_scenario.toml", "rb") as f:
        given = tomllib.load(f)["reference"]["x"]["waypoints"]
    x = (np.asarray(given["t"], float), np.asarray(given["value"], float))
    table = np.loadtxt(DATA / "waypoints_joint1.csv", delimiter=",", skiprows=1)
    joint1 = (table[:, 0], table[:, 1])
    np.testing.assert_allclose(evaluate(ref, x[0], 0)[:, 0, 0], x[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(evaluate(ref, joint1[0], 0)[:, 0, 4], joint1[1], rtol=0, atol=1e-12)
    times = np.linspace(-1.0, 0.7, 35)
    got = evaluate(ref, times, 2)
    for c, data in ((0, x), (4, joint1)):
        want = evaluate(interpolating_spline([data]), times, 2)[:, :, 0]
        np.testing.assert_allclose(got[:, :, c], want, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got[:, 0, 1], 0.01 * np.sin(3.0 * times), rtol=0, atol=1e-15)
    assert np.all(got[:, :, [2, 3, 5]] == 0.0)
    float32, _ = load_scenario(DATA / "waypoints_scenario.toml", n_joints=2, dtype=jnp.float32)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree_util.tree_leaves(float32))


def test_csv_is_read_relative_to_the_scenario_file(tmp_path, monkeypatch):
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    for name in ("waypoints_scenario.toml", "waypoints_joint1.csv"):
        shutil.copy(DATA / name, folder / name)
    monkeypatch.chdir(tmp_path)
    moved, _ = load_scenario(Path("elsewhere") / "waypoints_scenario.toml", n_joints=2)
    original, _ = load_scenario(DATA / "waypoints_scenario.toml", n_joints=2)
    for a, b in zip(jax.tree_util.tree_leaves(moved), jax.tree_util.tree_leaves(original)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_csv_and_waypoints_give_the_same_channel(tmp_path):
    (tmp_path / "yaw.csv").write_text("t, value\n0.0, 0.0\n1.0, 0.3\n\n2.0, -0.1\n")
    by_csv, _ = parse_scenario({"reference": {"yaw": {"csv": "yaw.csv"}}}, 1, base_dir=tmp_path)
    doc = {"reference": {"yaw": {"waypoints": {"t": [0, 1, 2], "value": [0.0, 0.3, -0.1]}}}}
    by_list, _ = parse_scenario(doc, 1)
    for a, b in zip(jax.tree_util.tree_leaves(by_csv), jax.tree_util.tree_leaves(by_list)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_files_without_data_keep_plain_sinusoids(tmp_path):
    scenario, _ = parse_scenario({"reference": {"x": {"offset": 1.0}}}, 2)
    assert type(scenario.reference) is Sinusoids


WAY = "[reference.x]\nwaypoints = {{ t = {t}, value = {v} }}\n"
BAD = {
    "not_increasing": (
        WAY.format(t="[0.0, 2.0, 2.0]", v="[0, 1, 2]"),
        r"reference\.x: field 'waypoints\.t': entry 3 \(t = 2\) is not after entry 2 \(t = 2\); "
        r"times must be strictly increasing",
    ),
    "decreasing": (WAY.format(t="[0.0, 2.0, 1.0]", v="[0, 1, 2]"), r"'waypoints\.t': entry 3 \(t = 1\) is not after"),
    "value_nan": (
        WAY.format(t="[0.0, 1.0, 2.0]", v="[0, nan, 2]"),
        r"reference\.x: field 'waypoints\.value': entry 2: must be finite",
    ),
    "time_string": (
        WAY.format(t="[0.0, 'one']", v="[0, 1]"),
        r"reference\.x: field 'waypoints\.t': entry 2: must be a number, got 'one'",
    ),
    "too_few": (
        WAY.format(t="[0.0]", v="[1.0]"),
        r"field 'waypoints\.t': the spline needs at least 2 waypoints, got 1; for a constant use 'offset'",
    ),
    "lengths_differ": (
        WAY.format(t="[0.0, 1.0, 2.0]", v="[0, 1]"),
        r"field 'waypoints\.value': has 2 entries but 't' has 3; give one value per time",
    ),
    "missing_value": ("[reference.x]\nwaypoints = { t = [0.0, 1.0] }\n", r"field 'waypoints\.value': missing"),
    "t_not_list": ("[reference.x]\nwaypoints = { t = 1.0, value = 2.0 }\n", r"'waypoints\.t': must be a list"),
    "waypoints_not_table": ("[reference.x]\nwaypoints = [0.0, 1.0]\n", r"field 'waypoints': must be a table"),
    "unknown_waypoint_key": (
        "[reference.x]\nwaypoints = { t = [0, 1], value = [0, 1], v = [1, 2] }\n",
        r"field 'waypoints\.v': unknown key; waypoints have only 't' \(s\) and 'value'",
    ),
    "unknown_channel": (
        "[reference.joint3]\nwaypoints = { t = [0, 1], value = [0, 1] }\n",
        r"reference: field 'joint3': unknown reference channel for a 2-joint arm",
    ),
    "with_terms": (
        "[reference.x]\noffset = 1.0\nwaypoints = { t = [0, 1], value = [0, 1] }\n",
        r"reference\.x: field 'offset': a channel is either sinusoids \('offset', 'terms'\) or data",
    ),
    "both_data": (
        "[reference.x]\ncsv = 'a.csv'\nwaypoints = { t = [0, 1], value = [0, 1] }\n",
        r"field 'csv': give either 'waypoints' or 'csv', not both",
    ),
    "disturbance_waypoints": (
        "[disturbance.z]\nwaypoints = { t = [0, 1], value = [0, 1] }\n",
        r"disturbance\.z: field 'waypoints': waypoints and csv are for reference channels",
    ),
    "csv_missing": (
        "[reference.x]\ncsv = 'nope.csv'\n",
        r"reference\.x: field 'csv': cannot read .*nope\.csv \(No such file",
    ),
    "csv_not_string": ("[reference.x]\ncsv = 3\n", r"field 'csv': must be a file name"),
    "csv_folder": ("[reference.x]\ncsv = '.'\n", r"field 'csv': cannot read"),
}
CSV = {
    "csv_no_header": (
        "0.0,1.0\n1.0,2.0\n",
        r"x\.csv, line 1: the first row must be the header 't,value', got '0\.0,1\.0'",
    ),
    "csv_not_increasing": (
        "t,value\n0,0\n1,1\n0.5,2\n",
        r"x\.csv, line 4: t = 0\.5 is not after the previous row's t = 1; times must be strictly increasing",
    ),
    "csv_nan": ("t,value\n0,0\n1,nan\n", r"x\.csv, line 3: column 'value' must be finite, got 'nan'"),
    "csv_text": ("t,value\n0,0\n1,abc\n", r"x\.csv, line 3: column 'value' must be a number, got 'abc'"),
    "csv_three_columns": ("t,value\n0,0,1\n1,1\n", r"x\.csv, line 2: expected 2 columns \(t, value\), got 3"),
    "csv_one_row": ("t,value\n0,0\n", r"x\.csv: the spline needs at least 2 rows after the header, got 1"),
    "csv_empty": ("", r"x\.csv is empty"),
    "csv_binary": (b"\xff\xfe\x00t,value", r"x\.csv is not a text file"),
}


@pytest.mark.parametrize("case", sorted(BAD) + sorted(CSV))
def test_bad_data_channel_raises_one_line(tmp_path, case):
    if case in CSV:
        content, pattern = CSV[case]
        target = tmp_path / "x.csv"
        target.write_bytes(content) if isinstance(content, bytes) else target.write_text(content)
        text = "[reference.x]\ncsv = 'x.csv'\n"
    else:
        text, pattern = BAD[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern) as info:
        load_scenario(path, n_joints=2)
    message = str(info.value)
    assert message.startswith(f"{path}: "), "the message must name the scenario file"
    assert "\n" not in message
    assert info.value.__cause__ is None


# ---------------------------------------------------------------- closed loop


def test_rollout_tracks_a_waypoint_reference(paper):
    """RISE on the nominal plant follows x and joint1 from data; one jit, vmapped over two scenarios."""
    model, nominal = paper
    scenario, _ = load_scenario(DATA / "waypoints_scenario.toml", n_joints=2)
    d = scenario.disturbance
    calm = scenario._replace(disturbance=d._replace(offset=0 * d.offset))
    ref = calm.reference
    half = calm._replace(reference=ref._replace(spline=ref.spline._replace(coeffs=0.5 * ref.spline.coeffs)))
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), calm, half)  # same shapes, so they stack
    rollout = make_rollout(model, "rise", SimSettings(duration=0.1, final_window=0.05))
    result = jax.jit(jax.vmap(rollout, in_axes=(None, None, None, 0)))(nominal, nominal, default_gains("rise"), batch)
    assert np.asarray(result.metrics.status).tolist() == [OK, OK]
    for b, (case, scale) in enumerate(((calm, 1.0), (half, 0.5))):
        traj = jax.tree.map(lambda x: np.asarray(x[b]), result.trajectory)
        wanted = evaluate(case.reference, traj.t, 0)[:, 0]
        np.testing.assert_allclose(traj.com_desired, wanted[:, :3], rtol=0, atol=1e-12)
        # The reference moves by ~1 cm and ~0.02 rad (times scale) in 0.1 s; the CoM stays
        # within 50 um of it and the joint within 0.5 mrad (measured: 18 um, 0.2 mrad).
        assert wanted[-1, 0] - wanted[0, 0] > 9e-3 * scale
        assert wanted[-1, 4] - wanted[0, 4] > 2e-2 * scale
        error = np.abs(traj.com - traj.com_desired).max(axis=0)
        assert np.all(error < 5e-5), error
        joint = np.abs(traj.q[:, 6] - wanted[:, 4]).max()
        assert joint < 5e-4, joint
