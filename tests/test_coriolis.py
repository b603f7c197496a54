"""The composite-body M, C qd and G equal the dense Jacobian formulas and autodiff of the Lagrangian (f64)."""

import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.physics.dynamics import (
    body_jacobians,
    coriolis_term,
    coriolis_term_lagrangian,
    dynamics_terms,
    mass_matrix,
    mass_matrix_from_jacobians,
)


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
        jac = body_jacobians(model, params, q)
        dense = mass_matrix_from_jacobians(jac)
        np.testing.assert_allclose(terms.mass_matrix, dense, rtol=1e-13, atol=1e-14 * float(jnp.max(jnp.abs(dense))))
        np.testing.assert_allclose(
            mass_matrix(model, params, q), dense, rtol=1e-13, atol=1e-14 * float(jnp.max(jnp.abs(dense)))
        )
        dense_gravity = model.gravity * jnp.einsum("b,bj->j", jac.mass, jac.linear[:, 2, :])
        np.testing.assert_allclose(
            terms.gravity, dense_gravity, rtol=1e-13, atol=1e-13 * float(jnp.max(jnp.abs(dense_gravity)))
        )
        np.testing.assert_allclose(terms.M_tr, dense[:3, 3:], rtol=1e-13, atol=1e-14 * float(jnp.max(jnp.abs(dense))))
        np.testing.assert_allclose(terms.M_rr, dense[3:, 3:], rtol=1e-13, atol=1e-14 * float(jnp.max(jnp.abs(dense))))
        np.testing.assert_allclose(dense[:3, :3], terms.total_mass * np.eye(3), rtol=1e-14)
