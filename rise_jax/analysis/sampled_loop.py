"""Is the sampled loop stable? The eigenvalues of the closed loop's map over a window of control periods.

Theorem 2 is a continuous-time result; the vehicle runs the controller once per control
period h, holds its command, and sees the plant through sensors, an estimator and lagging
actuators. The loop that decides whether a gain set flies is the discrete map of one
control period (:func:`rise_jax.loop.rollout.make_closed_loop`),

    x_{k+1} = F_k(x_k),    x = (q, qd, controller state, observer state, actuator state),

with every part's own state in x: the RISE integral and the command filter, the sensors'
holds and delay lines, the Kalman filters, the rotor thrusts and joint torques. Its
Jacobian over a window of N periods from a state the loop is in,

    Phi = dF_{N-1}/dx ... dF_1/dx dF_0/dx     (forward mode through the rollout's own code),

has spectral radius rho(Phi); per period rho^(1/N), and the slowest-decaying mode's
growth rate sigma = ln rho(Phi) / (N h) (1/s). sigma < 0: small errors decay; sigma > 0:
they grow, whatever the gains' continuous-time margins say. The window covers three
samples of the slowest sensor, so a held measurement is part of the map (N = 1 with
perfect sensing).

This is the complete form of the diagonal control-rate factor of
:mod:`rise_jax.analysis.control_rate`: it sees the coupling between coordinates (through the
inertia and the controller), growth of either sign, and the actuator's and estimator's
dynamics. States that only carry themselves (e2(0), a constant of the controller) add an
eigenvalue of exactly 1 that is not a mode of the loop; they are found from Phi (a row
equal to the unit row) and left out. The exact sign has derivative 0, so the RISE sign
term enters as the bounded input it is; with the smooth sign, its slope 1/eps is in the
map. The analysis is local (small errors about the window's starting state, no
saturation events in the window): a screening of the loop, not a proof about large
excursions. A loop that decays at rest may grow once the arm moves and the rotors work,
so windows can start along the flight (``every``, ``count`` of :func:`make_loop_spectrum`),
the loop flown between them by the rollout's own periods.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.loop.rollout import OK, SimSettings, failure_code, make_closed_loop

SAMPLES_PER_WINDOW = 3  # the window covers this many samples of the slowest sensor


class LoopSpectrum(NamedTuple):
    """The sampled loop's modes over one analysis window, at one or more times of the scenario."""

    radius: jnp.ndarray  # () rho(Phi)^(1/N): the largest eigenvalue magnitude per control period, over the windows flown
    growth_rate: jnp.ndarray  # () 1/s, the largest ln rho(Phi) / (N h) over the windows flown; > 0: small errors grow
    eigenvalues: jnp.ndarray  # (T, d) complex, of Phi at each time (the unit-row states' entries are 0)
    window: int  # N, control periods in the window
    growth_rates: jnp.ndarray  # (T,) 1/s, at each time (nan: the rollout failed before it)
    times: jnp.ndarray  # (T,) s, where each window starts


def analysis_window(model, settings: SimSettings) -> int:
    """N: control periods covering three samples of the profile's slowest sensor (1: perfect sensing)."""
    realism = settings.realism
    if realism.sensor is None:
        return 1
    params = realism.default_params(model, np.float64).sensor
    rates = [float(getattr(params, c).rate) for c in realism.sensor.channels]
    slowest = min(rates) if rates else math.inf
    if not math.isfinite(slowest) or slowest * settings.control_period >= 1.0:
        return 1
    return int(math.ceil(SAMPLES_PER_WINDOW / (slowest * settings.control_period)))


def windows_over(settings: SimSettings, every: float, most: int = 64) -> int:
    """How many analysis windows, ``every`` seconds apart from t = 0, fit the horizon (at most ``most``)."""
    if not every > 0:
        raise ValueError(f"the spacing of the analysis windows must be positive, got {every}")
    stride = max(1, int(round(every / settings.control_period)))
    return max(1, min(most, (settings.n_steps - 1) // stride + 1))


@jax.custom_jvp
def radius_and_eigenvalues(phi):
    """(rho(Phi) = max |lambda_i|, the eigenvalues) of a real square matrix; rho is
    differentiable where the largest eigenvalue is simple (one real eigenvalue or one
    complex pair), the eigenvalues are reported, not differentiated (their tangent is 0).

    The derivative of the eigenvalues that ``jnp.linalg.eigvals`` gives goes through the
    inverse of the whole eigenvector matrix, and the sampled loop's map is defective (its
    delay lines and held samples are nilpotent Jordan blocks: eigenvalue 0, one
    eigenvector for many states), so that inverse does not exist and the gradient is nan.
    The radius needs only its own eigenvalue's: with Phi v = lambda v and u^T Phi =
    lambda u^T, d lambda = u^T dPhi v / (u^T v) and d rho = Re(conj(lambda) d lambda) / rho.
    """
    eigenvalues = jnp.linalg.eigvals(phi)
    return jnp.max(jnp.abs(eigenvalues)), eigenvalues


@radius_and_eigenvalues.defjvp
def _radius_and_eigenvalues_jvp(primals, tangents):
    (phi,), (dphi,) = primals, tangents
    w, right = jnp.linalg.eig(phi)
    i = jnp.argmax(jnp.abs(w))
    lam, v = w[i], right[:, i]
    w_left, left = jnp.linalg.eig(phi.T)
    u = left[:, jnp.argmin(jnp.abs(w_left - lam))]  # the same eigenvalue's left eigenvector
    dlam = (u @ (dphi.astype(v.dtype) @ v)) / (u @ v)
    rho = jnp.abs(lam)
    return (rho, w), (jnp.real(jnp.conj(lam) * dlam) / rho, jnp.zeros_like(w))


def spectral_radius(phi):
    """rho(Phi), differentiable as :func:`radius_and_eigenvalues` says."""
    return radius_and_eigenvalues(phi)[0]


def make_loop_spectrum(model, controller: str, settings: SimSettings = SimSettings(), window: int | None = None,
                       every: float | None = None, count: int = 1):  # fmt: skip
    """``spectrum(true_params, nominal, gains, scenario, key=None, sign_eps=None, realism_params=None) -> LoopSpectrum``.

    Arguments as :func:`rise_jax.loop.rollout.make_rollout`'s ``run``. Not jitted;
    differentiable in the gains (the tuner's stability term). ``window``: control periods
    in the analysis window (default :func:`analysis_window`). ``count`` windows start at
    t = 0, ``every``, 2 ``every``, ...: the loop is flown (the rollout's own periods, its
    noise included) from one start to the next, and linearised about the state it
    reached. The gradient treats that state as given (the operating point is frozen);
    a rollout that failed before a start gives nan there.
    """
    start = make_closed_loop(model, controller, settings, forward_mode=True)
    n_window = analysis_window(model, settings) if window is None else int(window)
    if n_window < 1:
        raise ValueError(f"window must be a positive number of control periods, got {window}")
    if int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count}")
    period = settings.control_period
    stride = 0 if count == 1 else int(round(float(every) / period)) if every is not None else -1
    if count > 1 and stride < 1:
        raise ValueError(f"every must be at least one control period ({period:g} s) when count > 1, got {every}")
    if (count - 1) * stride >= settings.n_steps:
        raise ValueError(f"the last window starts at {(count - 1) * stride * period:g} s, past the {settings.duration:g} s horizon")

    def spectrum(true_params, nominal, gains, scenario, key=None, sign_eps=None, realism_params=None) -> LoopSpectrum:
        loop = start(true_params, nominal, gains, scenario, key, sign_eps, realism_params)
        leaves, treedef = jax.tree.flatten(loop.state)
        inexact = [jnp.issubdtype(jnp.result_type(leaf), jnp.inexact) for leaf in leaves]

        def flat(state):
            return jnp.concatenate([jnp.ravel(x) for x, f in zip(jax.tree.leaves(state), inexact) if f])

        sizes = [int(np.size(leaf)) for leaf, f in zip(leaves, inexact) if f]

        def state_of(x, like):
            parts = jnp.split(x, np.cumsum(sizes)[:-1]) if len(sizes) > 1 else [x]
            it = iter(parts)
            rebuilt = [next(it).reshape(jnp.shape(leaf)) if f else leaf for leaf, f in zip(jax.tree.leaves(like), inexact)]
            return jax.tree.unflatten(treedef, rebuilt)

        def fly(state, k0, steps):
            # Rematerialised: the gradient of Phi goes back through the forward-mode Jacobian,
            # and a period's residuals carry one copy per tangent (d of them); stored for every
            # period of the window and every draw they grow to gigabytes (docs/performance.md).
            # Recomputed instead, only the carry (the state and its d tangents) is kept per period.
            @jax.checkpoint
            def body(s, k):
                return loop.period(s, k)[0], None

            return jax.lax.scan(body, state, k0 + jnp.arange(steps, dtype=jnp.int32))[0]

        def modes(state, k0):
            phi = jax.jacfwd(lambda x: flat(fly(state_of(x, state), k0, n_window)))(flat(state))
            eye = jnp.eye(phi.shape[0], dtype=phi.dtype)
            # A state whose row is the unit row carries itself and nothing else reaches it: its
            # eigenvalue 1 is structural. Zeroing its row and column leaves the other modes as they are.
            carried = jax.lax.stop_gradient(jnp.all(jnp.abs(phi - eye) <= 1e-12, axis=1))
            keep = (~carried).astype(phi.dtype)
            return radius_and_eigenvalues(phi * keep[:, None] * keep[None, :])

        def flown(state, k0, steps):
            """(state ``steps`` periods on, whether the flight failed on the way: the rollout's tests)."""

            def body(carry, k):
                s, failed = carry
                following, log = loop.period(s, k)
                return (following, failed | (failure_code(following.q, following.qd, log.u) != OK)), None

            return jax.lax.scan(body, (state, jnp.bool_(False)), k0 + jnp.arange(steps, dtype=jnp.int32))[0]

        def segment(carry, i):
            state, k0, failed = carry
            rho, eigenvalues = modes(state, k0)
            rho = jnp.where(failed, jnp.nan, rho)
            if stride:
                following, failing = jax.lax.stop_gradient(flown(state, k0, stride))
                return (following, k0 + stride, failed | failing), (rho, eigenvalues)
            return (state, k0, failed), (rho, eigenvalues)

        start_carry = (loop.state, jnp.int32(0), jnp.bool_(False))
        _, (rho, eigenvalues) = jax.lax.scan(segment, start_carry, jnp.arange(count))
        growth = jnp.log(rho) / (n_window * period)
        times = jnp.arange(count, dtype=growth.dtype) * (stride * period)
        # Over the windows the flight reached (the first always is).
        return LoopSpectrum(jnp.nanmax(rho) ** (1.0 / n_window), jnp.nanmax(growth), eigenvalues, n_window, growth, times)

    return spectrum
