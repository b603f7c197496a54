"""The composite-body M, C qd and G equal the dense Jacobian formulas and autodiff of the Lagrangian (f64)."""

import jax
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


def _quantities(model, params, q, qd):
    """Every quantity compared below at one state: the fast terms and their dense references."""
    terms = dynamics_terms(model, params, q, qd)
    jac = body_jacobians(model, params, q)
    return {
        "fast": coriolis_term(model, params, q, qd),
        "reference": coriolis_term_lagrangian(model, params, q, qd),
        "mass_matrix": terms.mass_matrix,
        "mass_matrix_alone": mass_matrix(model, params, q),
        "dense": mass_matrix_from_jacobians(jac),
        "gravity": terms.gravity,
        "dense_gravity": model.gravity * jnp.einsum("b,bj->j", jac.mass, jac.linear[:, 2, :]),
        "M_tr": terms.M_tr,
        "M_rr": terms.M_rr,
        "total_mass": terms.total_mass,
    }


@pytest.mark.parametrize("path", [None, "tests/data/arm3_mixed.toml", "tests/data/no_arm.toml"])
def test_kane_coriolis_equals_lagrangian_autodiff(path):
    model, params = rise_jax.paper_model() if path is None else rise_jax.load_model(path)
    rng = np.random.default_rng(7)
    q = np.stack([rng.uniform(-1.2, 1.2, model.n_dof) if i % 2 == 0 else rng.normal(size=model.n_dof) * 2.0
                  for i in range(40)])  # fmt: skip
    q, qd = q[0::2], q[1::2]  # 20 states, drawn in the order of one (q, qd) pair after another
    # One program for the 20 states (compiling it costs less than running them op by op).
    batch = jax.jit(jax.vmap(lambda q, qd: _quantities(model, params, q, qd)))(jnp.asarray(q), jnp.asarray(qd))
    batch = {k: np.asarray(v) for k, v in batch.items()}
    for i in range(q.shape[0]):
        r = {k: v[i] for k, v in batch.items()}
        fast, reference, dense = r["fast"], r["reference"], r["dense"]
        np.testing.assert_allclose(fast, reference, rtol=1e-10, atol=1e-10 * float(np.max(np.abs(reference))))
        np.testing.assert_allclose(r["mass_matrix"], dense, rtol=1e-13, atol=1e-14 * float(np.max(np.abs(dense))))
        np.testing.assert_allclose(r["mass_matrix_alone"], dense, rtol=1e-13, atol=1e-14 * float(np.max(np.abs(dense))))
        dense_gravity = r["dense_gravity"]
        np.testing.assert_allclose(
            r["gravity"], dense_gravity, rtol=1e-13, atol=1e-13 * float(np.max(np.abs(dense_gravity)))
        )
        np.testing.assert_allclose(r["M_tr"], dense[:3, 3:], rtol=1e-13, atol=1e-14 * float(np.max(np.abs(dense))))
        np.testing.assert_allclose(r["M_rr"], dense[3:, 3:], rtol=1e-13, atol=1e-14 * float(np.max(np.abs(dense))))
        np.testing.assert_allclose(dense[:3, :3], r["total_mass"] * np.eye(3), rtol=1e-14)
