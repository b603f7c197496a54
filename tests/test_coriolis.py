"""C qd from the Jacobians' time derivative equals autodiff of the Lagrangian (f64)."""

import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.dynamics import coriolis_term, coriolis_term_lagrangian, dynamics_terms, gravity_vector, mass_matrix


@pytest.mark.parametrize("path", [None, "tests/data/arm3_mixed.toml", "tests/data/no_arm.toml"])
def test_kane_coriolis_equals_lagrangian_autodiff(path):
    model, params = rise_jax.paper_model() if path is None else rise_jax.load_model(path)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = jnp.asarray(rng.uniform(-1.2, 1.2, model.n_dof))
        qd = jnp.asarray(rng.normal(size=model.n_dof) * 2.0)
        fast, reference = coriolis_term(model, params, q, qd), coriolis_term_lagrangian(model, params, q, qd)
        np.testing.assert_allclose(fast, reference, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(reference))))
        terms = dynamics_terms(model, params, q, qd)
        np.testing.assert_allclose(terms.mass_matrix, mass_matrix(model, params, q), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(terms.gravity, gravity_vector(model, params, q), rtol=1e-13, atol=1e-15)
