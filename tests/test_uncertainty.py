"""Uncertainty sampler: reproducible per-index draws, physical inertias, distributions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from rise_jax.batch.uncertainty import (
    UncertaintySpec,
    inertia_basis,
    make_batch_sampler,
    make_sampler,
    perturb_inertia,
    scale_params,
)
from rise_jax.robot.model import check_inertia
from rise_jax.scenarios.references import paper_scenario

KEY = jax.random.PRNGKey(7)
_SAMPLERS = {}  # (model name, dtype, spec) -> jitted batch sampler: compile each once


def _disturbance(model):
    return paper_scenario(2, model.n_joints).disturbance


def _sampler(model, params, spec):
    cache_key = (model.name, str(jnp.asarray(params.base_mass).dtype), spec)
    if cache_key not in _SAMPLERS:
        _SAMPLERS[cache_key] = make_batch_sampler(params, _disturbance(model), spec)
    return _SAMPLERS[cache_key]


def _draws(model, params, spec, n, key=KEY):
    return _sampler(model, params, spec)(key, np.arange(n))


def _inertias(params):
    """(N, n+1, 3, 3) base and link inertias of a batch of draws."""
    return np.concatenate([np.asarray(params.base_inertia)[:, None], np.asarray(params.link_inertia)], axis=1)


def _nominal_masses(params):
    return np.concatenate([[float(params.base_mass)], np.asarray(params.link_mass)])


def _masses(params):
    return np.concatenate([np.asarray(params.base_mass)[:, None], np.asarray(params.link_mass)], axis=1)


def test_draw_i_is_the_same_on_any_batch_split(paper):
    """Draw i depends on (key, i) only: any split of the indices gives identical bits."""
    model, nominal = paper
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.01, disturbance_amplitude=0.2, disturbance_phase=0.3)
    sampler = _sampler(model, nominal, spec)
    whole = sampler(KEY, np.arange(10))
    order = np.array([7, 2, 9, 0, 5, 1, 8, 3, 6, 4])
    # Two halves of 5: one compiled batch size serves both parts of the split.
    parts = [sampler(KEY, idx) for idx in (np.arange(0, 5), np.arange(5, 10), order)]
    joined = jax.tree.map(lambda a, b: np.concatenate([a, b]), parts[0], parts[1])
    for a, b, c in zip(jax.tree.leaves(whole), jax.tree.leaves(joined), jax.tree.leaves(parts[2])):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(np.asarray(a)[order], c)
    # The unbatched sampler agrees (to rounding: XLA may fuse a different program differently).
    single = jax.jit(make_sampler(nominal, _disturbance(model), spec))(KEY, 7)
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(single)):
        np.testing.assert_allclose(np.asarray(a)[7], b, rtol=1e-15, atol=1e-18)
    # A typed key with the same seed gives the same stream.
    typed = sampler(jax.random.key(7), np.arange(10))
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(typed)):
        np.testing.assert_array_equal(a, b)
    # Another seed gives other draws.
    other = _draws(model, nominal, spec, 10, key=jax.random.PRNGKey(8))
    assert not np.any(np.asarray(other.params.base_mass) == np.asarray(whole.params.base_mass))


def test_uniform_errors_are_independent_and_uniform(paper):
    """Every mass and second moment gets its own U(-x, x) error (KS test, correlations)."""
    model, nominal = paper
    x, n = 0.3, 4000
    d = _draws(model, nominal, UncertaintySpec("uniform", x), n)
    eps_m = _masses(d.params) / _nominal_masses(nominal) - 1  # (n, 3)
    basis = inertia_basis(nominal)
    # Recover the second moments from the drawn (diagonal) inertias: s_i = tr/2 - lambda_i.
    lam = np.diagonal(_inertias(d.params), axis1=-2, axis2=-1)
    s = 0.5 * lam.sum(-1, keepdims=True) - lam
    nonzero = basis.second_moments > 0  # (3, 3): zero moments stay zero
    np.testing.assert_allclose(s[:, ~nonzero], 0.0, atol=1e-16)
    eps_s = (s / np.where(nonzero, basis.second_moments, 1.0))[:, nonzero] - 1  # (n, 6)
    errors = np.concatenate([eps_m, eps_s], axis=1)
    assert np.all(np.abs(errors) <= x * (1 + 1e-6))
    for column in errors.T:
        assert stats.kstest(column, stats.uniform(loc=-x, scale=2 * x).cdf).pvalue > 1e-3
    corr = np.corrcoef(errors.T)
    off = corr[~np.eye(len(corr), dtype=bool)]
    assert np.max(np.abs(off)) < 0.08, corr


def test_truncated_normal_errors(paper):
    """normal(sigma): truncated to (-1, 1); the KS test against scipy's truncnorm passes."""
    model, nominal = paper
    sigma, n = 0.6, 4000
    d = _draws(model, nominal, UncertaintySpec("normal", sigma), n)
    eps = (_masses(d.params) / _nominal_masses(nominal) - 1).ravel()
    assert np.all(np.abs(eps) < 1)
    reference = stats.truncnorm(-1 / sigma, 1 / sigma, scale=sigma)
    assert stats.kstest(eps, reference.cdf).pvalue > 1e-3
    assert abs(np.mean(eps)) < 0.02


@pytest.mark.parametrize("fixture", ["paper", "arm3"])
@pytest.mark.parametrize("spec", [UncertaintySpec("uniform", 0.99), UncertaintySpec("normal", 2.0)])
def test_every_draw_is_physical(request, fixture, spec):
    """Masses > 0; inertias symmetric PSD with the triangle inequality -- even at extreme sizes.

    The paper's base (flat: Ixx + Iyy = Izz) and link 2 (rod: Ixx = 0) sit on the
    triangle-inequality boundary; independent errors on the moments would break it.
    """
    model, nominal = request.getfixturevalue(fixture)
    d = _draws(model, nominal, spec, 500)
    assert np.all(_masses(d.params) > 0)
    inertias = _inertias(d.params)
    np.testing.assert_allclose(inertias, np.swapaxes(inertias, -1, -2), rtol=0, atol=1e-15)
    moments = np.linalg.eigvalsh(inertias)
    scale = moments.max(axis=-1, keepdims=True)
    assert np.all(moments >= -1e-12 * scale)
    a, b, c = moments[..., 0], moments[..., 1], moments[..., 2]
    assert np.all(a + b >= c - 1e-12 * scale[..., 0])
    for inertia in inertias.reshape(-1, 3, 3)[:200]:
        check_inertia(inertia, lambda msg: pytest.fail(msg))


def test_rod_stays_a_rod_and_flat_body_stays_flat(paper):
    """Degenerate bodies keep their shape: link 2 Ixx = 0, Iyy = Izz; base Izz = Ixx + Iyy."""
    model, nominal = paper
    d = _draws(model, nominal, UncertaintySpec("uniform", 0.3), 200)
    rod = np.asarray(d.params.link_inertia)[:, 1]
    assert np.all(rod[:, 0, 0] == 0) and np.all(rod[:, 1, 1] == rod[:, 2, 2])
    assert np.unique(rod[:, 1, 1]).size == 200
    base = np.asarray(d.params.base_inertia)
    np.testing.assert_allclose(base[:, 2, 2], base[:, 0, 0] + base[:, 1, 1], rtol=1e-14)
    assert np.corrcoef(base[:, 0, 0], base[:, 1, 1])[0, 1] < 0.15  # Ixx and Iyy independent


def test_second_moment_perturbation_matches_a_point_mass_body(arm3):
    """Independent reference: a body of 6 point masses on its principal axes at +-a_i has the
    nominal inertia; stretching axis i by sqrt(1 + eps_i) must give perturb_inertia's result."""
    _, nominal = arm3
    basis = inertia_basis(nominal)
    rng = np.random.default_rng(0)
    for axes, s, inertia in zip(basis.axes, basis.second_moments, [nominal.base_inertia, *nominal.link_inertia]):

        def cloud_inertia(half_lengths, axes=axes):
            total = np.zeros((3, 3))
            for i in range(3):
                for sign in (1.0, -1.0):
                    r = sign * half_lengths[i] * axes[:, i]
                    total += r @ r * np.eye(3) - np.outer(r, r)  # unit point masses
            return total

        a = np.sqrt(s / 2.0)  # 2 unit masses at +-a_i: second moment 2 a_i^2 = s_i
        np.testing.assert_allclose(cloud_inertia(a), inertia, rtol=1e-12, atol=1e-15)
        eps = rng.uniform(-0.5, 0.5, 3)
        expected = cloud_inertia(a * np.sqrt(1 + eps))
        np.testing.assert_allclose(perturb_inertia(axes, s, eps), expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("fixture", ["paper", "arm3"])
def test_scale_is_the_papers_uncertainty(request, fixture):
    """distribution 'scale' 0.3 == scale_params(nominal, 1.3): every draw, rotated inertias too."""
    model, nominal = request.getfixturevalue(fixture)
    d = _draws(model, nominal, UncertaintySpec("scale", 0.3), 3)
    expected = scale_params(nominal, 1.3)
    for got, want in zip(d.params, expected):
        for row in np.asarray(got):
            np.testing.assert_allclose(row, want, rtol=1e-14, atol=1e-18)
    np.testing.assert_array_equal(np.asarray(d.params.base_mass), np.asarray(expected.base_mass))
    np.testing.assert_array_equal(
        np.asarray(d.params.link_mass), np.broadcast_to(expected.link_mass, (3, model.n_joints))
    )


def test_com_offsets_and_disturbance_randomisation(paper):
    """Optional parts: bounded, on their own random streams (masses unchanged when switched on)."""
    model, nominal = paper
    plain = _draws(model, nominal, UncertaintySpec("uniform", 0.3), 300)
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.02, disturbance_amplitude=0.25, disturbance_phase=0.4)
    full = _draws(model, nominal, spec, 300)
    np.testing.assert_array_equal(plain.params.base_mass, full.params.base_mass)
    np.testing.assert_array_equal(plain.params.link_inertia, full.params.link_inertia)
    np.testing.assert_array_equal(plain.params.link_com, np.broadcast_to(nominal.link_com, (300, 2, 3)))
    offset = np.asarray(full.params.link_com) - np.asarray(nominal.link_com)
    assert np.all(np.abs(offset) <= 0.02) and np.std(offset) > 0.01
    nominal_dist = _disturbance(model)
    d = full.disturbance
    np.testing.assert_array_equal(d.omega, np.broadcast_to(nominal_dist.omega, d.omega.shape))
    amp0 = np.asarray(nominal_dist.amplitude)
    assert np.all(np.asarray(d.amplitude)[:, amp0 == 0] == 0)  # switched-off terms stay off
    ratio = np.asarray(d.amplitude)[:, amp0 != 0] / amp0[amp0 != 0]
    assert np.all(np.abs(ratio - 1) <= 0.25 * (1 + 1e-6)) and np.std(ratio) > 0.1
    shift = np.asarray(d.phase) - np.asarray(nominal_dist.phase)
    assert np.all(np.abs(shift) <= 0.4 * (1 + 1e-6)) and np.std(shift) > 0.15
    z = 2  # the constant 1 N on z
    assert np.all(np.abs(np.asarray(d.offset)[:, z] - 1.0) <= 0.25 * (1 + 1e-6))
    np.testing.assert_array_equal(np.asarray(plain.disturbance.amplitude)[0], amp0)


def test_float32_and_float64_runs_see_the_same_draws(paper):
    model, nominal = paper
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.01)
    d64 = _draws(model, nominal, spec, 50)
    d32 = _draws(model, nominal.astype(jnp.float32), spec, 50)
    assert np.asarray(d32.params.base_mass).dtype == np.float32
    for a, b in zip(d64.params, d32.params):
        np.testing.assert_allclose(np.asarray(b, np.float64), a, rtol=3e-7, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"distribution": "uniform", "magnitude": 1.0}, "[0, 1)"),
        ({"distribution": "uniform", "magnitude": -0.1}, "[0, 1)"),
        ({"distribution": "normal", "magnitude": -0.1}, "standard deviation"),
        ({"distribution": "scale", "magnitude": -1.0}, "> -1"),
        ({"distribution": "lognormal"}, "unknown distribution"),
        ({"com_offset": -0.01}, "com_offset"),
        ({"disturbance_amplitude": 1.5}, "disturbance_amplitude"),
        ({"magnitude": float("nan")}, "finite"),
    ],
)
def test_spec_validation(kwargs, needle):
    with pytest.raises(ValueError) as exc:
        UncertaintySpec(**kwargs)
    assert needle in str(exc.value)
