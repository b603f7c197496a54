"""The small kinematics helpers the hot path uses in place of jnp's slicing forms."""

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.physics.kinematics import components, cross, euler_rate_matrix, euler_rate_matrix_inverse


def test_cross_matches_jnp_cross_with_broadcasting():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(1, 4, 3)), rng.normal(size=(5, 4, 3))
    np.testing.assert_allclose(cross(a, b), jnp.cross(a, b), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cross(a[0, 0], b[0, 0]), np.cross(a[0, 0], b[0, 0]), rtol=1e-12)


def test_cross_reverse_mode_matches_jnp_cross():
    rng = np.random.default_rng(1)
    a, b, g = (jnp.asarray(rng.normal(size=(4, 3))) for _ in range(3))
    ours = jax.vjp(cross, a, b)[1](g)
    reference = jax.vjp(jnp.cross, a, b)[1](g)
    for x, y in zip(ours, reference):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


def test_components_are_the_slices():
    x = jnp.arange(24.0).reshape(2, 3, 4)
    for axis in (0, 1, 2, -1):
        parts = components(x, axis)
        assert len(parts) == x.shape[axis]
        for i, part in enumerate(parts):
            np.testing.assert_array_equal(part, jnp.take(x, i, axis=axis))


def test_euler_rate_matrix_inverse_near_the_pitch_limit():
    """Closed-form Q^{-1} stays an inverse up to |pitch| = 1.5 rad (Assumption 1: < pi/2)."""
    for pitch in (0.0, 0.7, -1.2, 1.5):
        phi = jnp.asarray([0.4, pitch, -2.0])
        np.testing.assert_allclose(euler_rate_matrix_inverse(phi) @ euler_rate_matrix(phi), np.eye(3), atol=1e-12)
