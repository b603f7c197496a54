"""Unrolled scalar elimination for the small linear solves of the hot path.

A value is a Python float (a constant known while tracing, such as the 0s above a
Cholesky factor's diagonal) or a JAX scalar; vectors are lists, matrices lists of rows; products
with constant 0 / 1 are resolved in Python.

Why: under ``vmap`` on CPU, ``jnp.linalg.solve`` of a tiny matrix is a batched LAPACK
call; written as scalar elimination, each JAX scalar becomes a contiguous (B,) vector
and the solve fuses into elementwise loops, about 3x cheaper per instance at batch 256
float32 (``experiments/profile_step.py`` times the pieces of a step). Only the solves are
written this way, not the whole dynamics: XLA's CPU fusion recomputes shared scalars
inside every consumer of unrolled code, so an unrolled dynamics fuses into about four times
its operation count and compiles about three times slower.
"""

from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp


def is_const(x) -> bool:
    return isinstance(x, numbers.Number)


def sub(a, b):
    if is_const(b) and b == 0:
        return a
    if is_const(a) and a == 0:
        return -b
    return a - b


def mul(a, b):
    for x, y in ((a, b), (b, a)):
        if is_const(x):
            if x == 0:
                return 0.0
            if x == 1:
                return y
            if x == -1:
                return -y
    return a * b


def entries(x):
    """A JAX array as nested lists of JAX scalars (x[i], x[i, j], ...)."""
    if x.ndim == 0:
        return x
    # One unstack per axis, not x[i] slices: its transpose is one stack (kinematics.components).
    return [entries(part) for part in jax.lax.unstack(x)] if x.shape[0] else []


def to_array(values, dtype):
    """Nested lists of values back to one JAX array (constants filled in)."""
    if isinstance(values, (list, tuple)):
        if len(values) == 0:
            return jnp.zeros((0,), dtype)
        return jnp.stack([to_array(v, dtype) for v in values])
    return jnp.asarray(values, dtype)


def cholesky_solve(a, b):
    """Solve a x = b, a symmetric positive definite (list of rows), by unrolled Cholesky.

    Not positive definite gives NaN (no exception inside jit); the rollout reports it.
    """
    return cholesky_substitute(cholesky_factor(a), b)


def cholesky_factor(a):
    """Lower-triangular L (list of rows, constant 0 above the diagonal) with a = L L^T."""
    m = len(a)
    L = [[0.0] * m for _ in range(m)]
    for j in range(m):
        diag = a[j][j]
        for k in range(j):
            diag = sub(diag, mul(L[j][k], L[j][k]))
        L[j][j] = jnp.sqrt(diag)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, m):
            off = a[i][j]
            for k in range(j):
                off = sub(off, mul(L[i][k], L[j][k]))
            L[i][j] = mul(off, inv)
    return L


def cholesky_substitute(L, b):
    """x with L L^T x = b: forward then backward substitution (linear in b)."""
    m = len(b)
    y = [0.0] * m
    for i in range(m):
        acc = b[i]
        for k in range(i):
            acc = sub(acc, mul(L[i][k], y[k]))
        y[i] = acc / L[i][i]
    x = [0.0] * m
    for i in reversed(range(m)):
        acc = y[i]
        for k in range(i + 1, m):
            acc = sub(acc, mul(L[k][i], x[k]))
        x[i] = acc / L[i][i]
    return x


@jax.custom_jvp
def spd_solve(a, b):
    """x = a^{-1} b for one SPD array a (m, m) and b (m,) by unrolled Cholesky.

    Its derivative is the textbook one, x' = a^{-1} (b' - a' x), solved with the same
    factor: reverse mode then transposes two triangular substitutions instead of
    differentiating through the factorisation's square roots and divisions.
    """
    return to_array(cholesky_solve(entries(a), entries(b)), b.dtype)


@spd_solve.defjvp
def _spd_solve_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    L = cholesky_factor(entries(a))
    x = to_array(cholesky_substitute(L, entries(b)), b.dtype)
    rhs = db - da @ x
    return x, to_array(cholesky_substitute(L, entries(rhs)), b.dtype)
