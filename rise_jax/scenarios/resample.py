"""Dense or noisy samples: a least-squares fit onto coarser knots before the spline.

A logged trajectory (a CSV reference sampled every few microseconds, with its values
rounded to a few digits) is a bad thing to interpolate: the spline passes through every
sample, so it differentiates the rounding noise, and the controller's feedforward
q_d'' (and eq. (9)'s attitude reference, from the CoM's acceleration) follows it. The
scenario parser therefore refuses samples closer than :data:`DENSE_SPACING` unless the
channel asks for ``resample``:

    [reference.joint1]
    csv = "logged.csv"
    resample = 0.01          # s: knots every 10 ms
    tolerance = 1e-4         # channel units: the largest |fit - sample| accepted

**The fit** (local least squares, Savitzky-Golay style, at the knots): knots
t_0 < t_1 < ... < t_K every ``resample`` seconds from the first sample to the last (the
last knot on the last sample). At every knot a cubic in s = (t - t_k) / h is fitted by
least squares to the samples with |t - t_k| <= h (h = ``resample``; at least
:data:`MIN_WINDOW_SAMPLES` of them), and its value at t_k is the knot's value. The
channel's spline (any ``interpolation``) then passes through the knots. A cubic window
reproduces any cubic exactly, so on a smooth signal the fit's error is O(h^4 y'''')
while the rounding noise is averaged over the window's samples. Finally every sample is
compared with the spline: the largest |spline(t_i) - y_i| above ``tolerance`` is an error
naming it and its time (the knots are too coarse for the signal, or the noise is larger
than the tolerance says).
"""

from __future__ import annotations

import math

import numpy as np

DENSE_SPACING = 1e-4  # s: samples closer than a tenth of the default 1 ms control period need `resample`
MIN_WINDOW_SAMPLES = 5  # samples a knot's cubic window needs (4 coefficients + 1)
_FIT_DEGREE = 3

__all__ = ["DENSE_SPACING", "MIN_WINDOW_SAMPLES", "dense_spacing", "least_squares_knots"]


def dense_spacing(t) -> float | None:
    """The smallest sample spacing when it is below :data:`DENSE_SPACING`, else None."""
    t = np.asarray(t, np.float64)
    if t.size < 2:
        return None
    smallest = float(np.min(np.diff(t)))
    return smallest if smallest < DENSE_SPACING else None


def least_squares_knots(t, y, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(knot times, knot values): the module docstring's local cubic fit at every knot.

    Raises:
        ValueError: ``spacing`` is not a positive finite number, or spans less than two
            knots of the data, or a knot's window holds fewer than
            :data:`MIN_WINDOW_SAMPLES` samples (the message names the knot's time).
    """
    t, y = np.asarray(t, np.float64), np.asarray(y, np.float64)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"resample must be a positive number of seconds, got {spacing!r}")
    span = t[-1] - t[0]
    if span < spacing:
        raise ValueError(f"resample = {spacing:g} s is longer than the samples' span ({span:g} s); use a shorter one")
    knots = np.linspace(t[0], t[-1], int(math.ceil(span / spacing - 1e-9)) + 1)
    h = knots[1] - knots[0]
    values = np.empty_like(knots)
    lows = np.searchsorted(t, knots - h, side="left")
    highs = np.searchsorted(t, knots + h, side="right")
    for k, (low, high) in enumerate(zip(lows, highs)):
        if high - low < MIN_WINDOW_SAMPLES:
            raise ValueError(
                f"resample = {spacing:g} s: only {high - low} sample(s) within +-{h:.3g} s of t = {knots[k]:.6g} s "
                f"(at least {MIN_WINDOW_SAMPLES} needed); use a longer resample step"
            )
        s = (t[low:high] - knots[k]) / h
        basis = np.vander(s, _FIT_DEGREE + 1, increasing=True)
        coefficients = np.linalg.lstsq(basis, y[low:high], rcond=None)[0]
        values[k] = coefficients[0]
    return knots, values
