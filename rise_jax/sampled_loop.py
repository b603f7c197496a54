"""Is the sampled loop stable? The eigenvalues of the closed loop's map over a window of control periods.

Theorem 2 is a continuous-time result; the vehicle runs the controller once per control
period h, holds its command, and sees the plant through sensors, an estimator and lagging
actuators. The loop that decides whether a gain set flies is the discrete map of one
control period (:func:`rise_jax.rollout.make_closed_loop`),

    x_{k+1} = F_k(x_k),    x = (q, qd, controller state, observer state, actuator state),

with every part's own state in x: the RISE integral and the command filter, the sensors'
holds and delay lines, the Kalman filters, the rotor thrusts and joint torques. Its
Jacobian over a window of N periods from the start of a scenario,

    Phi = dF_{N-1}/dx ... dF_1/dx dF_0/dx     (forward mode through the rollout's own code),

has spectral radius rho(Phi); per period rho^(1/N), and the slowest-decaying mode's
growth rate sigma = ln rho(Phi) / (N h) (1/s). sigma < 0: small errors decay; sigma > 0:
they grow, whatever the gains' continuous-time margins say. The window covers three
samples of the slowest sensor, so a held measurement is part of the map (N = 1 with
perfect sensing).

This is the complete form of the diagonal control-rate factor of
:mod:`rise_jax.control_rate`: it sees the coupling between coordinates (through the
inertia and the controller), growth of either sign, and the actuator's and estimator's
dynamics. States that only carry themselves (e2(0), a constant of the controller) add an
eigenvalue of exactly 1 that is not a mode of the loop; they are found from Phi (a row
equal to the unit row) and left out. The exact sign has derivative 0, so the RISE sign
term enters as the bounded input it is; with the smooth sign, its slope 1/eps is in the
map. The analysis is local (small errors about the scenario's start, no saturation
events in the window): a screening of the loop, not a proof about large excursions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.rollout import SimSettings, make_closed_loop

SAMPLES_PER_WINDOW = 3  # the window covers this many samples of the slowest sensor


class LoopSpectrum(NamedTuple):
    """The sampled loop's modes over one analysis window (see the module docstring)."""

    radius: jnp.ndarray  # () rho(Phi)^(1/N): the largest eigenvalue magnitude per control period
    growth_rate: jnp.ndarray  # () 1/s, ln rho(Phi) / (N h); > 0: small errors grow
    eigenvalues: jnp.ndarray  # (d,) complex, of Phi (the unit-row states' entries are 0)
    window: int  # N, control periods in the window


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


def make_loop_spectrum(model, controller: str, settings: SimSettings = SimSettings(), window: int | None = None):
    """``spectrum(true_params, nominal, gains, scenario, key=None, sign_eps=None, realism_params=None) -> LoopSpectrum``.

    Arguments as :func:`rise_jax.rollout.make_rollout`'s ``run``. Not jitted;
    differentiable in the gains (the tuner's stability term). ``window``: control periods
    in the analysis window (default :func:`analysis_window`).
    """
    start = make_closed_loop(model, controller, settings, forward_mode=True)
    n_window = analysis_window(model, settings) if window is None else int(window)
    if n_window < 1:
        raise ValueError(f"window must be a positive number of control periods, got {window}")
    period = settings.control_period

    def spectrum(true_params, nominal, gains, scenario, key=None, sign_eps=None, realism_params=None) -> LoopSpectrum:
        loop = start(true_params, nominal, gains, scenario, key, sign_eps, realism_params)
        leaves, treedef = jax.tree.flatten(loop.state)
        inexact = [jnp.issubdtype(jnp.result_type(leaf), jnp.inexact) for leaf in leaves]
        floats = [jnp.ravel(leaf) for leaf, f in zip(leaves, inexact) if f]
        sizes = [x.size for x in floats]
        x0 = jnp.concatenate(floats)

        def state_of(x):
            parts = jnp.split(x, np.cumsum(sizes)[:-1]) if len(sizes) > 1 else [x]
            it = iter(parts)
            rebuilt = [next(it).reshape(jnp.shape(leaf)) if f else leaf for leaf, f in zip(leaves, inexact)]
            return jax.tree.unflatten(treedef, rebuilt)

        def window_map(x):
            def body(state, k):
                return loop.period(state, k)[0], None

            final, _ = jax.lax.scan(body, state_of(x), jnp.arange(n_window, dtype=jnp.int32))
            out = [jnp.ravel(leaf) for leaf in jax.tree.leaves(final) if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact)]
            return jnp.concatenate(out)

        phi = jax.jacfwd(window_map)(x0)
        eye = jnp.eye(phi.shape[0], dtype=phi.dtype)
        # A state whose row is the unit row carries itself and nothing else reaches it: its
        # eigenvalue 1 is structural. Zeroing its row and column leaves the other modes as they are.
        carried = jax.lax.stop_gradient(jnp.all(jnp.abs(phi - eye) <= 1e-12, axis=1))
        keep = (~carried).astype(phi.dtype)
        phi = phi * keep[:, None] * keep[None, :]
        eigenvalues = jnp.linalg.eigvals(phi)
        rho = jnp.max(jnp.abs(eigenvalues))
        growth = jnp.log(rho) / (n_window * period)
        return LoopSpectrum(rho ** (1.0 / n_window), growth, eigenvalues, n_window)

    return spectrum
