"""Parameter uncertainty: the true plant's parameters as a perturbation of the nominal ones.

Two ways to make a true plant:

* :func:`scale_params` -- the paper's single case (section V): every mass and inertia x1.3.
* :func:`make_sampler` -- Monte Carlo draws. Every mass and every principal second moment
  of every body (base and links) gets its own independent relative error; optionally
  the link CoMs get absolute offsets and the disturbance's amplitudes and phases are
  randomised. Draw ``i`` of a seed depends only on ``(key, i)`` (its key is
  ``jax.random.fold_in(key, i)``), so any batch split or chunk size gives the same draws.

**How inertias are perturbed (and why they stay physical).** Independent errors on the
three principal moments break the triangle inequality I1 + I2 >= I3 for half of all
draws of any body that sits on its boundary -- the paper's base (a flat body,
Ixx + Iyy = Izz) and link 2 (a thin rod, Ixx = 0, Iyy = Izz) both do. So we perturb the
body's *second moments of mass* instead: with I = V diag(lambda) V^T,

    s_i = (lambda_j + lambda_k - lambda_i) / 2 = integral of rho x_i^2 dV >= 0   (principal axes)
    s_i' = (1 + eps_i) s_i,        lambda_i' = s_j' + s_k',        I' = V diag(lambda') V^T.

Any eps_i > -1 gives s_i' >= 0, which is exactly "symmetric PSD + triangle inequality"
(Wensing, Kim, Slotine, "Linear matrix inequalities for physically consistent inertial
parameter identification", RA-L 2018). The principal axes V are the nominal ones, so a
full inertia matrix changes in every entry while staying symmetric. A uniform(+-x) error
on the s_i keeps every principal moment's relative error within +-x (lambda_i' / lambda_i - 1
is a weighted mean of two eps); a thin rod stays a rod, a flat body stays flat. With
all eps equal to x, I' = (1 + x) I: the paper's scaling.

Distributions (:class:`UncertaintySpec`), for every relative error eps:

* ``uniform``: eps ~ U(-x, x), 0 <= x < 1 (the default, x = 0.3);
* ``normal``: eps ~ N(0, x^2) truncated to (-1, 1): masses and second moments stay
  positive (inertias physical) and the errors stay zero-mean;
* ``scale``: eps = x for every parameter (x = 0.3 is the paper's 1.3), x > -1.

CoM offsets (``com_offset``, m, per axis of every link's CoM) and disturbance phase
shifts (``disturbance_phase``, rad, per term) are absolute: U(-c, c), N(0, c^2)
(untruncated) or +c. Disturbance amplitude errors (``disturbance_amplitude``, relative,
per term, and per channel offset -- the constant term) follow the mass rule.

Each draw also carries its own key for the rollout's measurement noise (used only when
``SimSettings.noise_q`` / ``noise_qd`` > 0), from its own stream of the draw's key.

All random errors are drawn in float32 and then cast to the nominal's dtype, so a
float32 and a float64 run see the same draws (``scale`` errors are exact in either).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.robot.model import PhysicalParams
from rise_jax.scenarios.references import Sinusoids

DISTRIBUTIONS = ("uniform", "normal", "scale")

# Independent streams of one draw's key: enabling CoM offsets or disturbance
# randomisation does not change the mass and inertia errors of the same draw.
_MASS, _INERTIA, _COM, _DIST_AMPLITUDE, _DIST_OFFSET, _DIST_PHASE, _NOISE = range(7)


def scale_params(params: PhysicalParams, factor) -> PhysicalParams:
    """The paper's uncertainty (section V): every mass and inertia times ``factor`` (1.3).

    CoM offsets are geometry and stay as they are.
    """
    return params._replace(
        base_mass=params.base_mass * factor,
        base_inertia=params.base_inertia * factor,
        link_mass=params.link_mass * factor,
        link_inertia=params.link_inertia * factor,
    )


@dataclass(frozen=True)
class UncertaintySpec:
    """What is uncertain and how much (static: hashable, resolved before tracing).

    Attributes:
        distribution: ``"uniform"``, ``"normal"`` or ``"scale"`` (module docstring).
        magnitude: relative size x of the mass / second-moment errors: the half-width
            (uniform), sigma (normal) or the fixed error (scale; 0.3 = the paper's x1.3).
        com_offset: m; size of the absolute offset of each link CoM coordinate (0: none).
        disturbance_amplitude: relative size of the error of every disturbance amplitude
            and constant offset (0: the scenario's disturbance as it is).
        disturbance_phase: rad; size of the shift of every disturbance term's phase.
    """

    distribution: str = "uniform"
    magnitude: float = 0.3
    com_offset: float = 0.0
    disturbance_amplitude: float = 0.0
    disturbance_phase: float = 0.0

    def __post_init__(self):
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"unknown distribution {self.distribution!r}; choose one of {', '.join(DISTRIBUTIONS)}")
        for name in ("magnitude", "com_offset", "disturbance_amplitude", "disturbance_phase"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"uncertainty {name} must be a finite number, got {value!r}")
        for name in ("magnitude", "disturbance_amplitude"):
            _check_relative(self.distribution, name, getattr(self, name))
        for name in ("com_offset", "disturbance_phase"):
            if self.distribution != "scale" and getattr(self, name) < 0:
                raise ValueError(f"uncertainty {name} must be >= 0 for {self.distribution}, got {getattr(self, name)}")

    @property
    def randomises_disturbance(self) -> bool:
        return self.disturbance_amplitude != 0 or self.disturbance_phase != 0


def _check_relative(distribution: str, name: str, x: float) -> None:
    if distribution == "uniform" and not 0 <= x < 1:
        raise ValueError(f"uniform {name} must be in [0, 1) (a half-width; 1 would allow zero mass), got {x}")
    if distribution == "normal" and x < 0:
        raise ValueError(f"normal {name} is a standard deviation and must be >= 0, got {x}")
    if distribution == "scale" and not x > -1:
        raise ValueError(f"scale {name} must be > -1 (factor 1 + x > 0), got {x}")


class Draw(NamedTuple):
    """One uncertainty draw: the TRUE plant of a rollout (the controller keeps the nominal)."""

    params: PhysicalParams  # true masses, inertias, link CoMs
    disturbance: Sinusoids  # true disturbance (the scenario's unless randomised)
    noise_key: jnp.ndarray  # (2,) uint32, raw key of the draw's measurement noise (SimSettings.noise_*)


def _relative(key, shape, distribution: str, x: float, dtype):
    """Relative errors of the given shape in ``dtype`` (random ones drawn in float32)."""
    if distribution == "scale":
        return jnp.full(shape, x, dtype)  # exact: 1 + 0.3 is float64's 1.3
    if x == 0:
        return jnp.zeros(shape, dtype)
    if distribution == "uniform":
        eps = jax.random.uniform(key, shape, jnp.float32, minval=-x, maxval=x)
    else:
        eps = x * jax.random.truncated_normal(key, -1.0 / x, 1.0 / x, shape, jnp.float32)
    return eps.astype(dtype)


def _absolute(key, shape, distribution: str, c: float, dtype):
    """Absolute offsets of the given shape in ``dtype`` (random ones drawn in float32)."""
    if distribution == "scale":
        return jnp.full(shape, c, dtype)
    if c == 0:
        return jnp.zeros(shape, dtype)
    if distribution == "uniform":
        return jax.random.uniform(key, shape, jnp.float32, minval=-c, maxval=c).astype(dtype)
    return (c * jax.random.normal(key, shape, jnp.float32)).astype(dtype)


class InertiaBasis(NamedTuple):
    """Nominal inertias in principal form (numpy, float64), one row per body (base first)."""

    axes: np.ndarray  # (n+1, 3, 3) principal axes V (columns), I = V diag(lambda) V^T
    second_moments: np.ndarray  # (n+1, 3) kg m^2, s_i = tr(I)/2 - lambda_i >= 0


def inertia_basis(params: PhysicalParams) -> InertiaBasis:
    """Principal axes and second moments of the nominal base and link inertias.

    A diagonal inertia keeps the body axes exactly (no eigen-solver, so repeated moments
    -- a rod, a flat body -- cannot pick an arbitrary rotated basis).
    """
    inertias = np.concatenate(
        [np.asarray(params.base_inertia, np.float64)[None], np.asarray(params.link_inertia, np.float64)], axis=0
    )
    axes, moments = [], []
    for inertia in inertias:
        sym = 0.5 * (inertia + inertia.T)
        if np.all(sym == np.diag(np.diag(sym))):
            lam, vec = np.diag(sym).copy(), np.eye(3)
        else:
            lam, vec = np.linalg.eigh(sym)
        axes.append(vec)
        moments.append(np.maximum(0.5 * lam.sum() - lam, 0.0))
    return InertiaBasis(np.array(axes).reshape(-1, 3, 3), np.array(moments).reshape(-1, 3))


def perturb_inertia(axes, second_moments, eps):
    """I' = V diag(lambda') V^T with lambda_i' = sum_j s_j' - s_i', s' = (1 + eps) s.

    Args:
        axes: (..., 3, 3) principal axes V. second_moments: (..., 3) s >= 0, kg m^2.
        eps: (..., 3) relative errors of the second moments, > -1.
    Returns:
        (..., 3, 3) symmetric PSD inertia obeying the triangle inequality, kg m^2.
    """
    s = second_moments * (1 + eps)
    s1, s2, s3 = s[..., 0], s[..., 1], s[..., 2]
    lam = jnp.stack([s2 + s3, s1 + s3, s1 + s2], axis=-1)  # pairwise sums: exact zeros, no cancellation
    return jnp.einsum("...ij,...j,...kj->...ik", axes, lam, axes)


def make_sampler(nominal: PhysicalParams, disturbance: Sinusoids, spec: UncertaintySpec) -> Callable:
    """Build ``sample(key, index) -> Draw``: draw ``index`` of the stream of ``key`` (pure, jittable).

    Args:
        nominal: the nominal parameters (the controller's model); any float dtype.
        disturbance: the scenario's disturbance (kept as is unless ``spec`` randomises it).
        spec: what is uncertain and how much.
    Returns:
        ``sample(key, index)``: ``key`` a ``jax.random`` key (typed or raw uint32),
        ``index`` an integer scalar; the draw's own key is ``fold_in(key, index)``.
        Batch it with ``jax.vmap(sample, in_axes=(None, 0))`` (or :func:`sample_draws`).
    """
    basis = inertia_basis(nominal)
    dtype = jnp.asarray(nominal.base_mass).dtype
    n = int(np.asarray(nominal.link_mass).shape[0])
    kind, x = spec.distribution, spec.magnitude
    axes = jnp.asarray(basis.axes, dtype)
    moments = jnp.asarray(basis.second_moments, dtype)
    masses = jnp.concatenate([jnp.asarray(nominal.base_mass, dtype)[None], jnp.asarray(nominal.link_mass, dtype)])
    link_com = jnp.asarray(nominal.link_com, dtype)
    dist = Sinusoids(*(jnp.asarray(leaf) for leaf in disturbance))

    def sample(key, index) -> Draw:
        k = jax.random.fold_in(key, index)
        stream = lambda s: jax.random.fold_in(k, s)  # noqa: E731
        eps_mass = _relative(stream(_MASS), (n + 1,), kind, x, dtype)
        eps_inertia = _relative(stream(_INERTIA), (n + 1, 3), kind, x, dtype)
        new_masses = masses * (1 + eps_mass)
        inertias = perturb_inertia(axes, moments, eps_inertia)
        com = link_com + _absolute(stream(_COM), (n, 3), kind, spec.com_offset, dtype)
        params = PhysicalParams(new_masses[0], inertias[0], new_masses[1:], inertias[1:], com)
        out = dist
        if spec.randomises_disturbance:
            a = spec.disturbance_amplitude
            ddt = dist.amplitude.dtype
            eps_amp = _relative(stream(_DIST_AMPLITUDE), dist.amplitude.shape, kind, a, ddt)
            eps_off = _relative(stream(_DIST_OFFSET), dist.offset.shape, kind, a, ddt)
            shift = _absolute(stream(_DIST_PHASE), dist.phase.shape, kind, spec.disturbance_phase, ddt)
            out = Sinusoids(
                offset=dist.offset * (1 + eps_off),
                amplitude=dist.amplitude * (1 + eps_amp),
                omega=dist.omega,
                phase=dist.phase + shift,
            )
        noise = stream(_NOISE)
        noise = jax.random.key_data(noise) if jnp.issubdtype(noise.dtype, jax.dtypes.prng_key) else noise
        return Draw(params, out, noise)

    return sample


def make_batch_sampler(nominal: PhysicalParams, disturbance: Sinusoids, spec: UncertaintySpec) -> Callable:
    """Jitted ``sample(key, indices) -> Draw``: draws ``indices`` ((B,) ints), stacked on axis 0.

    Build it once and reuse it: each call of a new sampler compiles again.
    """
    sample = make_sampler(nominal, disturbance, spec)
    return jax.jit(lambda key, indices: jax.vmap(sample, in_axes=(None, 0))(key, jnp.asarray(indices, jnp.uint32)))


def sample_draws(key, nominal: PhysicalParams, disturbance: Sinusoids, spec: UncertaintySpec, indices) -> Draw:
    """Draws ``indices`` (an int array, shape (B,)) of ``key``'s stream, stacked on axis 0 (one-off use)."""
    return make_batch_sampler(nominal, disturbance, spec)(key, indices)
