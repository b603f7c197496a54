"""Recursive Newton-Euler inverse dynamics and the plant's implicit reverse-mode rule (f64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.physics.dynamics import (
    body_jacobians,
    coriolis_term_lagrangian,
    forward_dynamics,
    generalized_force,
    inverse_dynamics,
    mass_matrix_from_jacobians,
    plant_accelerations,
)

MODELS = [None, "tests/data/arm3_mixed.toml", "tests/data/no_arm.toml"]


def _load(path):
    return rise_jax.paper_model() if path is None else rise_jax.load_model(path)


def _state(model, seed):
    rng = np.random.default_rng(seed)
    q = jnp.asarray(rng.uniform(-1.2, 1.2, model.n_dof))
    qd = jnp.asarray(rng.normal(size=model.n_dof) * 2.0)
    u = jnp.asarray(rng.normal(size=model.n_inputs) * 3.0)
    delta = jnp.asarray(rng.normal(size=model.n_dof))
    return q, qd, u, delta


@pytest.mark.parametrize("path", MODELS)
def test_inverse_dynamics_equals_dense_eom(path):
    """ID(q, qd, qdd) = M qdd + C qd + G with the dense M, autodiff-Lagrangian C qd and g sum m J_z."""
    model, params = _load(path)
    rng = np.random.default_rng(11)

    @jax.jit  # one program for the five states (op by op, each state would trace the autodiff again)
    def both(q, qd, qdd):
        jac = body_jacobians(model, params, q)
        gravity = model.gravity * jnp.einsum("b,bj->j", jac.mass, jac.linear[:, 2, :])
        dense = mass_matrix_from_jacobians(jac) @ qdd + coriolis_term_lagrangian(model, params, q, qd) + gravity
        return inverse_dynamics(model, params, q, qd, qdd), dense

    for k in range(5):
        q, qd, _, _ = _state(model, k)
        qdd = jnp.asarray(rng.normal(size=model.n_dof) * 3.0)
        ours, dense = both(q, qd, qdd)
        np.testing.assert_allclose(ours, dense, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(dense))))


@pytest.mark.parametrize("path", MODELS)
def test_inverse_dynamics_inverts_forward_dynamics(path):
    model, params = _load(path)
    for k in range(5):
        q, qd, u, delta = _state(model, 20 + k)
        qdd = forward_dynamics(model, params, q, qd, u, delta)
        force = generalized_force(model, q, u, delta)
        np.testing.assert_allclose(
            inverse_dynamics(model, params, q, qd, qdd), force, rtol=1e-11, atol=1e-12 * float(jnp.max(jnp.abs(force)))
        )


@pytest.mark.parametrize("path", MODELS)
def test_plant_vjp_equals_autodiff_of_forward_dynamics(path):
    """The implicit rule (VJP of the ID residual at M^-1 g) equals reverse mode through the solve.

    Inertia cotangents are compared symmetrised: the two formulas use I_i (symmetric) in
    products of different orientation, so only the symmetric part of d/dI is defined.
    """
    model, params = _load(path)
    rng = np.random.default_rng(5)
    for k in range(3):
        args = (params, *_state(model, 40 + k))
        g = jnp.asarray(rng.normal(size=model.n_dof))
        ours = jax.grad(lambda *a: plant_accelerations(model, *a) @ g, argnums=tuple(range(5)))(*args)
        reference = jax.grad(lambda *a: forward_dynamics(model, *a) @ g, argnums=tuple(range(5)))(*args)
        np.testing.assert_allclose(plant_accelerations(model, *args), forward_dynamics(model, *args), rtol=1e-14)
        for name, a, b in zip(params._fields, ours[0], reference[0]):
            if name.endswith("inertia"):
                a, b = a + jnp.swapaxes(a, -1, -2), b + jnp.swapaxes(b, -1, -2)
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * (1.0 + float(jnp.max(jnp.abs(b), initial=0.0))), err_msg=name)
        for name, a, b in zip(("q", "qd", "u", "delta"), ours[1:], reference[1:]):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(b), initial=1.0)), err_msg=name)


def test_plant_vjp_can_fail():
    """A wrong cotangent solve (M^-1 g replaced by g) is caught by the comparison above."""
    model, params = _load(None)
    args = (params, *_state(model, 3))
    g = jnp.ones(model.n_dof)
    _, vjp = jax.vjp(
        lambda q: (
            generalized_force(model, q, args[3], args[4])
            - inverse_dynamics(model, params, q, args[2], forward_dynamics(model, *args))
        ),
        args[1],
    )
    wrong = vjp(g)[0]
    right = jax.grad(lambda q: forward_dynamics(model, params, q, *args[2:]) @ g)(args[1])
    assert float(jnp.max(jnp.abs(wrong - right))) > 1e-3 * float(jnp.max(jnp.abs(right)))
