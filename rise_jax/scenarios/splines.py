"""Interpolating splines through data, with exact derivatives evaluated in JAX.

A reference channel given as samples (waypoints or a CSV time series) is interpolated in
one of three ways (``interpolation`` of :func:`interpolating_spline`, :data:`INTERPOLATIONS`):

========  ======  ==============================  ==================================
option    degree  continuity on [t_0, t_N]        between two samples
========  ======  ==============================  ==================================
smooth    7       C^6                             can overshoot the two samples
stop      7       C^3 (order 4 jumps at samples)  monotone, at rest at every sample
monotone  7       C^3 (order 4 jumps at samples)  monotone, moving through samples
========  ======  ==============================  ==================================

Each passes through every sample exactly, has derivatives 1-3 zero at t_0 and t_N, and
holds the end values outside [t_0, t_N], so every option is C^3 for all t. Channels of
different options share one :class:`Spline` (all degree 7).

**What the consumers need.** The controller reads q_d, q_d', q_d'' of every channel
(``reference.derivatives(t, order=2)`` in cascade.py). Its desired roll/pitch of eq. (9)
is a function of the virtual input u_u and of T_bar, which contain x_d'', y_d'', z_d''.
Their derivatives are not taken from the reference: a second-order command filter
(cascade.py, ``filter_wn``, ``filter_zeta``) driven by eq. (9) supplies roll_d', roll_d'',
pitch_d', pitch_d'' (its state x2 and x2'), which are continuous whenever its input is.
So the controller needs C^2 of every channel (for x_d, y_d, z_d that makes the eq. (9)
attitude, and through the filter its rate and acceleration, continuous). Every option
gives C^3 and is accepted on every channel. The theory check (theory.py) needs more of
the CoM channels: its G(t) contains roll_d'' and pitch_d'' of eq. (9) at zero error,
which reach x_d'''', and N_d = G', N_d' = G'' reach the fifth and sixth derivatives.
Only "smooth" keeps N_d and N_d' continuous there. With "stop" or "monotone" on x, y or
z, G jumps at every interior sample, so N_d has an impulse there that the check's sup
over a time grid does not see: its Lemma 2 bound does not cover such a reference. On
the joint and yaw channels N_d stays continuous and N_d' jumps at the samples (as for
the inverse-kinematics joint reference).

**"smooth"**: a spline of odd degree k = 2r + 1 (default :data:`DEGREE` = 7, r = 3):

* it passes through every sample (t_i, y_i) exactly;
* it is C^(k-1) (C^6 for k = 7) on [t_0, t_N]: derivatives up to order k - 1 are
  continuous across the samples, order k is piecewise constant;
* it is *clamped*: derivatives 1 .. r (1, 2, 3 for k = 7) are zero at t_0 and t_N, so
  holding the end values outside [t_0, t_N] (value y_0 or y_N, every derivative zero)
  keeps the reference C^r for all t; derivatives r + 1 .. k - 1 jump to zero there.

Why degree 7: the controller uses q_d, q_d', q_d'' (cascade.py), but the theory check
(theory.py) takes roll_d, pitch_d from eq. (9), a function of the CoM reference's
acceleration, and differentiates G(t) (which contains q_f,d'' = roll_d'' ...) twice for
N_d and N_d'. That reaches the sixth derivative of x_d, y_d, z_d, so C^6 is what keeps N_d
and N_d' continuous between the first and last sample (on the paper's arm, a degree-5
spline makes N_d jump at a sample by ~8 % of its size; degree 7 agrees to 1e-13).

This is the spline ``scipy.interpolate.make_interp_spline(t, y, k, bc_type=(clamp, clamp))``
with ``clamp = [(1, 0.0), ..., (r, 0.0)]`` (the tests compare the two); it is computed here
with a banded solve so that importing the package does not load ``scipy.interpolate``
(~0.4 s at every command-line start).

Fitting (numpy, once, at load time): on each interval [t_i, t_i+1] of length h_i the
polynomial in s = (t - t_i) / h_i in [0, 1] is fixed by the values and the first r
derivatives at both ends (Hermite data); the unknown derivatives at the interior samples
come from continuity of derivatives r + 1 .. 2r there, a banded linear system.

Like any interpolating spline it can overshoot between unevenly spaced samples:
waypoints 0, 0.5, 0.5 at t = 0, 2, 5 s peak at 0.68 near 2.9 s
(``pytest -n 0 tests/test_splines.py -k overshoot``).

**"stop" and "monotone"** (:func:`fit_shape_preserving`): on each interval the
polynomial of degree 7 in s that matches the values y_i, y_i+1 and the slopes m_i, m_i+1
and has second and third derivatives 0 at both ends,

    p(s) = y_i + (y_i+1 - y_i) P(s) + h_i m_i A(s) + h_i m_i+1 B(s),
    P(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7,

(A, B: the slope columns of the Hermite matrices below). Orders 0-3 agree across a
sample by construction (the value, the shared slope, 0, 0), so the spline is C^3; order
4 jumps. "stop" has every slope 0: the rest-to-rest step P on every interval, at rest
(velocity, acceleration and jerk 0) at every sample. "monotone" takes the PCHIP slopes
(:func:`monotone_slopes`: the Fritsch-Butland weighted harmonic mean of the adjacent
secants that ``scipy.interpolate.PchipInterpolator`` uses, 0 at a local extremum of the
data and at both ends), limited to |m_i| <= M |d| for both adjacent secants d, with
M = :data:`MONOTONE_SLOPE_LIMIT` = 1.8. The classic Fritsch-Carlson cubic is C^1 only
(its second derivative, and with it the eq. (9) attitude, jumps at the samples); this
variant keeps PCHIP's shape preservation at degree 7 and is C^3.

*Why both stay within [min, max] of their two samples.* With d = (y_i+1 - y_i) / h_i and
the normalised slopes a = m_i / d, b = m_i+1 / d (both in [0, M]: a PCHIP slope is 0 or
has the sign of both adjacent secants),

    dp/ds = h_i d q(s),   q(s) = 140 s^3 (1-s)^3 + a (1-s)^3 g(s) + b s^3 g(1-s),
    g(s) = 1 + 3 s + 6 s^2 - 70 s^3.

q is linear in (a, b), so the (a, b) with q >= 0 on [0, 1] form a convex set, which
contains the square [0, M]^2 if it contains its corners. (0, 0): q = 140 s^3 (1-s)^3.
(M, 0): q = (1-s)^3 (M (1 + 3 s + 6 s^2) + (140 - 70 M) s^3), every term >= 0 for M <= 2;
(0, M) by symmetry. (M, M): (1-s)^3 g(s) + s^3 g(1-s) = 1 - 140 u^3 with u = s (1-s) <= 1/4,
so q = M - (M - 1) 140 u^3 >= M - (M - 1) 35/16, positive for M < 35/19 (0.05 for M = 1.8).
So p is monotone on every interval and never leaves its two samples' range.

Evaluation (JAX): one ``jnp.searchsorted`` for the interval, Horner's rule in s; the j-th
derivative differentiates the coefficients (c_m -> m!/(m-j)! c_m) and divides by h^j, so
no derivative is taken by autodiff. ``jax.jvp`` along t of an evaluated derivative is
still exact inside an interval (the interval index carries no tangent).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

DEGREE = 7  # spline degree used for scenario files
MIN_POINTS = 2  # a clamped spline needs two samples (one interval with Hermite ends)

INTERPOLATIONS = ("smooth", "stop", "monotone")  # the ``interpolation`` options, see the module docstring
HERMITE_DEGREE = 7  # polynomial degree of "stop" and "monotone" (derivatives 0..3 matched at each sample)
MONOTONE_SLOPE_LIMIT = 1.8  # M: "monotone" slopes satisfy |y_i'| <= M |secant| on both sides (< 35/19)

__all__ = [
    "DEGREE",
    "HERMITE_DEGREE",
    "INTERPOLATIONS",
    "MIN_POINTS",
    "MONOTONE_SLOPE_LIMIT",
    "Spline",
    "check_samples",
    "fit_clamped",
    "fit_shape_preserving",
    "interpolating_spline",
    "monotone_slopes",
]


class Spline(NamedTuple):
    """C channels of one piecewise polynomial on shared breakpoints (a pytree).

    On interval i, channel c is sum_m coeffs[c, i, m] s^m with s = (t - breaks[i]) / h_i,
    h_i = breaks[i + 1] - breaks[i]. A channel without data, or outside its own sample
    range, has constant intervals. Before breaks[0] and from breaks[-1] on, every channel
    holds its end value with zero derivatives. Evaluation is right-continuous: at a
    breakpoint the interval to its right is used (so at t_N every derivative is the
    hold's 0; orders 1 .. r of the left limit are 0 too, higher ones are not).
    """

    breaks: jnp.ndarray  # (S + 1,) s, strictly increasing
    coeffs: jnp.ndarray  # (C, S, k + 1) channel units, powers of s in increasing order

    def derivatives(self, t, order: int = 2):
        """[x(t), x'(t), ..., x^(order)(t)], each (C,); t is a scalar time, s."""
        breaks, coeffs = self.breaks, self.coeffs
        n_intervals, degree = coeffs.shape[-2], coeffs.shape[-1] - 1
        i = jnp.clip(jnp.searchsorted(breaks, t, side="right") - 1, 0, n_intervals - 1)
        left = breaks[i]
        h = breaks[i + 1] - left
        # Right-continuous like the interval search: from t_N on, the end value is held.
        before, after = t < breaks[0], t >= breaks[-1]
        inside = ~(before | after)
        # s only where the polynomial is used, so neither its value nor its tangent can be
        # inf or NaN far outside the data (jnp.where would pass a NaN tangent through).
        s = jnp.where(inside, (t - left) / h, jnp.zeros_like(left))
        local = jnp.take(coeffs, i, axis=-2)  # (C, k + 1)
        out = []
        for j in range(order + 1):
            if j > degree:
                out.append(jnp.zeros_like(local[..., 0]))
                continue
            factors = jnp.asarray([math.perm(m, j) for m in range(j, degree + 1)], local.dtype)
            value = _horner(local[..., j:] * factors, s) / h**j
            if j == 0:
                start = coeffs[..., 0, 0]
                end = jnp.sum(coeffs[..., -1, :], axis=-1)
                value = jnp.where(before, start, jnp.where(after, end, value))
            else:
                value = jnp.where(inside, value, jnp.zeros_like(value))
            out.append(value)
        return out

    def __call__(self, t):
        return self.derivatives(t, order=0)[0]


def _horner(coefficients, s):
    """sum_m coefficients[..., m] s^m."""
    acc = coefficients[..., -1]
    for m in range(coefficients.shape[-1] - 2, -1, -1):
        acc = acc * s + coefficients[..., m]
    return acc


def check_samples(t, y, min_points: int = MIN_POINTS) -> str | None:
    """Why (t, y) cannot be fitted, or None. Callers with richer context check first."""
    t, y = np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if t.ndim != 1 or y.shape != t.shape:
        return f"t and y must be 1-D of the same length, got shapes {t.shape} and {y.shape}"
    if t.shape[0] < min_points:
        return f"need at least {min_points} samples, got {t.shape[0]}"
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        return "samples must be finite"
    if np.any(np.diff(t) <= 0):
        return "times must be strictly increasing"
    return None


def _hermite_matrices(r: int):
    """(H_left, H_right), each (2r + 2, r + 1): coefficients in s from scaled end data.

    With L_j = h^j y^(j)(t_i) and R_j = h^j y^(j)(t_i+1), j = 0..r, the interval's
    coefficients are c = H_left L + H_right R. Computed in exact rationals, so the
    identity part (c_j = L_j / j!, in particular c_0 = y_i) is exact in floating point.
    """
    k = 2 * r + 1
    # Right-end conditions: sum_m perm(m, j) c_m = R_j; split c into known low (m <= r) and
    # unknown high (m > r) parts.
    q = [[Fraction(math.perm(m, j)) for m in range(r + 1, k + 1)] for j in range(r + 1)]
    p = [[Fraction(math.perm(m, j)) for m in range(r + 1)] for j in range(r + 1)]
    q_inv = _inverse(q)
    low = [[Fraction(int(m == j), math.factorial(j)) for j in range(r + 1)] for m in range(r + 1)]  # c_lo = low L
    p_low = _matmul(p, low)
    high_left = [[-x for x in row] for row in _matmul(q_inv, p_low)]
    high_right = q_inv
    zeros = [[Fraction(0)] * (r + 1) for _ in range(r + 1)]
    left = np.array(low + high_left, dtype=np.float64)
    right = np.array(zeros + high_right, dtype=np.float64)
    return left, right


def _matmul(a, b):
    return [[sum(a[i][m] * b[m][j] for m in range(len(b))) for j in range(len(b[0]))] for i in range(len(a))]


def _inverse(a):
    """Gauss-Jordan inverse of a small square matrix of Fractions."""
    n = len(a)
    m = [row[:] + [Fraction(int(i == j)) for j in range(n)] for i, row in enumerate(a)]
    for col in range(n):
        pivot = next(r for r in range(col, n) if m[r][col] != 0)
        m[col], m[pivot] = m[pivot], m[col]
        scale = m[col][col]
        m[col] = [x / scale for x in m[col]]
        for r in range(n):
            if r != col and m[r][col] != 0:
                factor = m[r][col]
                m[r] = [x - factor * y for x, y in zip(m[r], m[col])]
    return [row[n:] for row in m]


def fit_clamped(t, y, degree: int = DEGREE) -> tuple[np.ndarray, np.ndarray]:
    """Clamped interpolating spline of odd ``degree`` through (t, y): (breaks (N,), coeffs (N - 1, k + 1)).

    ``coeffs[i, m]`` multiplies s^m, s = (t - t_i) / (t_i+1 - t_i). Raises ValueError on
    samples :func:`check_samples` rejects.
    """
    if degree < 3 or degree % 2 == 0:
        raise ValueError(f"spline degree must be odd and >= 3, got {degree}")
    problem = check_samples(t, y)
    if problem is not None:
        raise ValueError(problem)
    t, y = np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64)
    r = (degree - 1) // 2
    n = t.shape[0]
    h = np.diff(t)  # (n - 1,)
    h_left, h_right = _hermite_matrices(r)
    orders = np.arange(r + 1)
    # Derivatives m = r+1 .. 2r of an interval's polynomial (in s) at s = 0 and s = 1, as
    # rows acting on its coefficients.
    cont = np.arange(r + 1, 2 * r + 1)
    at0 = np.array([[math.factorial(m) * (c == m) for c in range(degree + 1)] for m in cont], dtype=np.float64)
    at1 = np.array([[math.perm(c, m) for c in range(degree + 1)] for m in cont], dtype=np.float64)
    d0_left, d0_right = at0 @ h_left, at0 @ h_right  # (r, r + 1): d^m/ds^m at s = 0
    d1_left, d1_right = at1 @ h_left, at1 @ h_right  # at s = 1

    derivs = np.zeros((n, r + 1))  # y^(j)(t_i), j = 0..r; clamped ends stay 0 for j >= 1
    derivs[:, 0] = y
    interior = n - 2
    if interior > 0:
        # Unknowns z[i, j-1] = y_i^(j) g_i^j at interior samples i = 1..n-2, with g_i the
        # mean of the adjacent intervals, and equation m at sample i multiplied by g_i^m:
        # both O(1) on a quasi-uniform grid, which keeps the system well scaled.
        g = 0.5 * (h[:-1] + h[1:])  # (n - 2,)
        size = interior * r
        band = 2 * r - 1
        ab = np.zeros((2 * band + 1, size))
        rhs = np.zeros(size)
        m_pow = cont[None, :, None].astype(np.float64)  # (1, r, 1)
        j_pow = orders[1:].astype(np.float64)  # (r,)
        ha, hb = h[:-1, None, None], h[1:, None, None]  # intervals left and right of each sample
        left_scale = (g[:, None, None] / ha) ** m_pow  # (A, r, 1)
        right_scale = (g[:, None, None] / hb) ** m_pow
        ha_j, hb_j = ha ** orders, hb ** orders  # (A, 1, r + 1)
        # Equation m at interior sample i: (p_{i-1}^(m)(1) / ha^m - p_i^(m)(0) / hb^m) g_i^m = 0,
        # a (r, r + 1) block on the derivatives at samples i - 1, i, i + 1.
        blocks = (
            left_scale * d1_left * ha_j,
            left_scale * d1_right * ha_j - right_scale * d0_left * hb_j,
            -right_scale * d0_right * hb_j,
        )
        a = np.arange(interior)
        rows = a[:, None, None] * r + np.arange(r)[None, :, None]  # (A, r, 1)
        for offset, block in zip((-1, 0, 1), blocks):
            rhs -= (block[:, :, 0] * y[a + 1 + offset, None]).reshape(-1)  # values are data
            b = a + offset  # interior index of the sample; the clamped end samples have none
            keep = (b >= 0) & (b < interior)
            scaled = block[keep, :, 1:] / g[b[keep], None, None] ** j_pow  # acts on z
            cols = b[keep, None, None] * r + np.arange(r)[None, None, :]  # (A', 1, r)
            rows_k = np.broadcast_to(rows[keep], scaled.shape)
            cols_k = np.broadcast_to(cols, scaled.shape)
            ab[band + rows_k - cols_k, cols_k] = scaled
        import scipy.linalg  # on first use: 0.4 s of every command's start otherwise

        z = scipy.linalg.solve_banded((band, band), ab, rhs)
        derivs[1:-1, 1:] = z.reshape(interior, r) / g[:, None] ** j_pow[None, :]

    scaled_left = derivs[:-1] * h[:, None] ** orders[None, :]  # (n - 1, r + 1)
    scaled_right = derivs[1:] * h[:, None] ** orders[None, :]
    coeffs = scaled_left @ h_left.T + scaled_right @ h_right.T
    coeffs[:, 0] = y[:-1]  # exact: the Hermite identity part, without rounding from the product
    return t, coeffs


def _shift(coeffs, alpha, beta):
    """Coefficients in u of p(alpha + beta u) for stacked polynomials.

    coeffs (U, k + 1) in increasing powers, alpha and beta (U,); out[:, m] =
    beta^m p^(m)(alpha) / m! = beta^m sum_c binom(c, m) coeffs[:, c] alpha^(c - m).
    """
    k = coeffs.shape[-1] - 1
    m, c = np.arange(k + 1)[:, None], np.arange(k + 1)[None, :]
    binom = np.array([[math.comb(cc, mm) for cc in range(k + 1)] for mm in range(k + 1)], dtype=np.float64)
    powers = alpha[:, None, None] ** np.maximum(c - m, 0)  # (U, k + 1, k + 1); zeroed below c < m by binom
    return np.einsum("umc,uc->um", binom * powers, coeffs) * beta[:, None] ** np.arange(k + 1)


def monotone_slopes(t, y) -> np.ndarray:
    """Sample slopes (N,) of the "monotone" spline: PCHIP's, limited to the degree-7 bound.

    Interior samples take the Fritsch-Butland weighted harmonic mean of the adjacent
    secants d_{i-1}, d_i (``scipy.interpolate.PchipInterpolator``'s interior slopes, the
    tests compare them): 0 where the secants differ in sign or one is 0, else
    (w1 + w2) / (w1 / d_{i-1} + w2 / d_i), w1 = 2 h_i + h_{i-1}, w2 = h_i + 2 h_{i-1}; then
    |slope| <= M min(|d_{i-1}|, |d_i|), M = :data:`MONOTONE_SLOPE_LIMIT`. The two end
    slopes are 0 (clamped, like "smooth").
    """
    t, y = np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64)
    h = np.diff(t)
    d = np.diff(y) / h
    slopes = np.zeros_like(y)
    if t.shape[0] > 2:
        d0, d1, h0, h1 = d[:-1], d[1:], h[:-1], h[1:]
        same = (np.sign(d0) * np.sign(d1)) > 0
        w1, w2 = 2.0 * h1 + h0, h1 + 2.0 * h0
        with np.errstate(divide="ignore", invalid="ignore"):
            mean = np.where(same, (w1 + w2) / (w1 / d0 + w2 / d1), 0.0)
        limit = MONOTONE_SLOPE_LIMIT * np.minimum(np.abs(d0), np.abs(d1))
        slopes[1:-1] = np.sign(mean) * np.minimum(np.abs(mean), limit)
    return slopes


def fit_shape_preserving(t, y, interpolation: str = "stop") -> tuple[np.ndarray, np.ndarray]:
    """Piecewise degree-7 Hermite interpolant through (t, y): (breaks (N,), coeffs (N - 1, 8)).

    On each interval the polynomial matches the values and the slopes at both ends and has
    second and third derivatives 0 there; the slopes are 0 ("stop") or
    :func:`monotone_slopes` ("monotone"). Same layout as :func:`fit_clamped`.
    """
    if interpolation not in ("stop", "monotone"):
        raise ValueError(f"shape-preserving interpolation is 'stop' or 'monotone', got {interpolation!r}")
    problem = check_samples(t, y)
    if problem is not None:
        raise ValueError(problem)
    t, y = np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64)
    h = np.diff(t)
    left, right = _hermite_matrices((HERMITE_DEGREE - 1) // 2)
    # c = y_i e_0 + (y_i+1 - y_i) P + h y_i' A + h y_i+1' B, with P the rest-to-rest step
    # 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 (column 0 of H_right) and A, B the slope columns.
    step, at_left, at_right = right[:, 0], left[:, 1], right[:, 1]
    coeffs = np.diff(y)[:, None] * step[None, :]
    if interpolation == "monotone":
        slopes = monotone_slopes(t, y)
        coeffs += (h * slopes[:-1])[:, None] * at_left[None, :] + (h * slopes[1:])[:, None] * at_right[None, :]
    coeffs[:, 0] = y[:-1]
    return t, coeffs


def _fit(t, y, interpolation: str, degree: int):
    if interpolation == "smooth":
        return fit_clamped(t, y, degree)
    return fit_shape_preserving(t, y, interpolation)


def _interpolations(interpolation, n_channels: int) -> list[str]:
    """One option per channel from a string or a sequence (None entries: "smooth")."""
    options = [interpolation] * n_channels if isinstance(interpolation, str) else list(interpolation)
    if len(options) != n_channels:
        raise ValueError(f"interpolation: got {len(options)} options for {n_channels} channels")
    options = ["smooth" if o is None else o for o in options]
    for o in options:
        if o not in INTERPOLATIONS:
            raise ValueError(f"unknown interpolation {o!r}; choose one of {', '.join(map(repr, INTERPOLATIONS))}")
    return options


def interpolating_spline(channels, degree: int = DEGREE, dtype=None, interpolation="smooth") -> Spline:
    """A :class:`Spline` of ``len(channels)`` channels; each entry is ``(t, y)`` or None (zero).

    ``interpolation``: "smooth" (:func:`fit_clamped` of ``degree``), "stop" or "monotone"
    (:func:`fit_shape_preserving`, degree 7), or a sequence with one option per channel.
    Every channel is fitted on its own samples and re-expressed exactly on the union of
    all channels' sample times (outside its own range it holds its end values), so
    evaluation needs a single interval search. The table's degree is the largest of the
    channels' (``degree`` when every channel is "smooth"); lower-degree polynomials are
    padded with zero coefficients.
    """
    options = _interpolations(interpolation, len(channels))
    fits = [None if c is None else _fit(c[0], c[1], o, degree) for c, o in zip(channels, options)]
    given = [f for f in fits if f is not None]
    if not given:
        breaks = np.array([0.0, 1.0])
    else:
        breaks = np.unique(np.concatenate([b for b, _ in given]))
    width = max([degree + 1] + [coeffs.shape[-1] for _, coeffs in given])
    table = np.zeros((len(channels), breaks.shape[0] - 1, width))
    for c, fit in enumerate(fits):
        if fit is None:
            continue
        own, coeffs = fit
        coeffs = np.pad(coeffs, ((0, 0), (0, width - coeffs.shape[-1])))
        first, last = coeffs[0, 0], float(np.asarray(channels[c][1], dtype=np.float64)[-1])
        if own.shape == breaks.shape and np.array_equal(own, breaks):
            table[c] = coeffs
            continue
        u0, u1 = breaks[:-1], breaks[1:]
        before, after = u0 < own[0], u0 >= own[-1]
        table[c, before, 0] = first
        table[c, after, 0] = last
        inside = ~(before | after)
        j = np.minimum(np.searchsorted(own, u0[inside], side="right") - 1, own.shape[0] - 2)
        hj = own[j + 1] - own[j]
        table[c, inside] = _shift(coeffs[j], (u0[inside] - own[j]) / hj, (u1[inside] - u0[inside]) / hj)
        on_sample = u0[inside] == own[j]  # keep a datum bit for bit
        table[c, np.flatnonzero(inside)[on_sample], 0] = coeffs[j[on_sample], 0]
    return Spline(breaks=jnp.asarray(breaks, dtype), coeffs=jnp.asarray(table, dtype))
