"""The unrolled small solves of the hot path (rise_jax.physics.unrolled) against LAPACK, with derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.physics import unrolled as ur


def _spd(rng, m):
    a = rng.normal(size=(m, m))
    return a @ a.T + m * np.eye(m)


@pytest.mark.parametrize("m", [1, 3, 8])
def test_spd_solve_value_jvp_and_vjp_match_lapack(m):
    rng = np.random.default_rng(m)
    a, b = jnp.asarray(_spd(rng, m)), jnp.asarray(rng.normal(size=m))
    da, db = jnp.asarray(rng.normal(size=(m, m))), jnp.asarray(rng.normal(size=m))
    np.testing.assert_allclose(ur.spd_solve(a, b), jnp.linalg.solve(a, b), rtol=1e-12)
    # Forward mode (custom rule) against LAPACK's derivative.
    _, tangent = jax.jvp(ur.spd_solve, (a, b), (da, db))
    _, reference = jax.jvp(jnp.linalg.solve, (a, b), (da, db))
    np.testing.assert_allclose(tangent, reference, rtol=1e-10, atol=1e-13)
    # Reverse mode (the rule transposed), including under vmap as the rollout uses it.
    weights = jnp.asarray(rng.normal(size=m))
    grads = jax.grad(lambda a, b: weights @ ur.spd_solve(a, b), argnums=(0, 1))(a, b)
    expected = jax.grad(lambda a, b: weights @ jnp.linalg.solve(a, b), argnums=(0, 1))(a, b)
    for g, e in zip(grads, expected):
        np.testing.assert_allclose(g, e, rtol=1e-10, atol=1e-13)
    batched = jax.vmap(jax.grad(lambda a, b: weights @ ur.spd_solve(a, b)))(jnp.stack([a, 2 * a]), jnp.stack([b, b]))
    np.testing.assert_allclose(batched[0], expected[0], rtol=1e-10, atol=1e-13)
    # Second order (the tuner never needs it, but jax.hessian users might).
    hess = jax.hessian(lambda b: jnp.sum(ur.spd_solve(a, b) ** 2))(b)
    ainv = np.linalg.inv(np.asarray(a))
    np.testing.assert_allclose(hess, 2 * ainv.T @ ainv, rtol=1e-9, atol=1e-12)


def test_spd_solve_of_an_indefinite_matrix_is_nan():
    a = jnp.asarray(np.diag([1.0, -1.0, 2.0]))
    assert np.all(np.isnan(np.asarray(ur.spd_solve(a, jnp.ones(3)))))
