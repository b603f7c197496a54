"""End-effector references: joint references from a tool trajectory by inverse kinematics.

Given a desired world position of the tool point (the model's ``[tool]``) p_ee(t), and the
usual CoM and yaw references p_d(t), yaw_d(t), find joint angles theta(t) with

    tool(theta, t) = p_ee(t),   tool(theta, t) = tool_position(model, nominal, q(theta, t)),

where q(theta, t) = [p; 0; 0; yaw_d(t); theta] is the **hover pose** (roll = pitch = 0) with
the base placed so that the NOMINAL CoM is at p_d(t): p = p_d - system_com([0; 0, 0, yaw_d;
theta]). This is the pose that defines "the tool on the reference" in the rollout's tool
metric (``Metrics.rms_ee_error``) except for roll and pitch: the rollout uses the desired
attitude of eq. (9), which tilts with the CoM acceleration and the attitude loop; the IK
pose is level. While the CoM reference accelerates, the tool on the reference therefore
differs from p_ee(t) by the effect of that tilt (zero in hover).

**Solve** (numpy grid, JAX, float64, once at load time). On a time grid t_0 < ... < t_N
(uniform, plus every breakpoint of a spline channel of the inputs) each time is solved by
damped least squares (Levenberg-Marquardt),

    dtheta = J^T (J J^T + lambda^2 I)^-1 e,   e = p_ee - tool(theta),   J = d tool / d theta,

(J by ``jax.jacfwd``; the step is shortened to at most ``max_step`` rad), a fixed number of
iterations per time inside one ``lax.scan`` over the grid, warm-started from the previous
time's solution advanced by its Taylor polynomial (the derivatives below). The first time
starts from ``theta0`` and gets more iterations. A fixed point has J^T e = 0, so with n
joints the result is the least-squares solution in both non-square cases: for n < 3 (an
over-determined task: the tool moves on an n-dimensional set for a given CoM and yaw) the
closest reachable point, for n > 3 (redundant) one of the exact solutions. After the
iterations, a residual |e| above ``tolerance`` (default 1e-9 m) at any grid time is a
``ValueError`` naming the first such time and its residual: the point is out of reach (or
the solve has not converged there).

**Derivatives** by the implicit function theorem, exactly, at every grid time, order by
order. Along a solution e(theta(t), t) = 0. If theta(t + s) = sum_{j<k} theta^(j) s^j / j!
+ theta^(k) s^k / k! + O(s^(k+1)), the k-th s-derivative of e at s = 0 is g_k - J theta^(k),
where g_k is that derivative of e along the known part alone (k nested ``jax.jvp`` in the
scalar s; the base moves with p_d and yaw_d, and every reference enters as its degree-r
Taylor polynomial at the grid time, whose derivatives up to order r are its own), so
theta^(k) = J^+ g_k. k = 1 is theta' = J^+ (p_ee' - d tool/dt at fixed theta). The
pseudo-inverse is J^+ = (J^T J)^-1 J^T for n <= 3 (J^-1 for n = 3; for n < 3 exact when
the tool path is reachable, which the tolerance enforces) and J^T (J J^T)^-1 for n > 3
(the minimum-norm choice at every order).
No finite differences. For n > 3 the grid solutions come from the warm-started solve, which
picks its own point of the solution set; the derivatives are those of the minimum-norm path
through each grid solution, so the joint reference between grid times is only as exact as
the two agree (n <= 3 has no such choice).

**Joint reference.** Between grid times each joint is the Hermite polynomial of degree
2r + 1 = 7 (r = :data:`HERMITE_ORDER` = 3) that matches theta and its first three
derivatives at both ends of the interval: exact at the grid times for orders 0-3 and C^3
in time. The controller uses orders 0-2 and the theory check's N_d order 3 (continuous);
its N_d' reaches order 4, piecewise continuous here (it jumps at the grid times, by an
amount that shrinks with the step). Between grid times the polynomial deviates from the
true IK solution by O(h^8) with grid step h (about 2e-13 rad for h = 0.02 s on the tests'
3-joint arm). It is stored as a :class:`~rise_jax.scenarios.splines.Spline` (breakpoints = the grid),
and the result is a :class:`~rise_jax.scenarios.references.Reference` whose x, y, z, yaw channels are
those of the given CoM reference: its sinusoids unchanged, its spline channels (degree 7,
:mod:`rise_jax.scenarios.splines`) re-expressed on the same grid by the same Hermite rule, exact up
to rounding because every breakpoint of the input inside the grid is a grid time. Outside
[t_0, t_N] every spline channel holds its end value with zero derivatives (the Spline's
rule): let the grid cover the rollout horizon.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.physics.kinematics import system_com, tool_position
from rise_jax.scenarios.references import Reference, Scenario, Sinusoids
from rise_jax.scenarios.splines import Spline

HERMITE_ORDER = 3  # derivatives matched at each grid time; the joint spline has degree 2r + 1
DEFAULT_STEP = 0.02  # s, grid step
DEFAULT_TOLERANCE = 1e-9  # m, largest tool residual accepted at a grid time
DEFAULT_DAMPING = 1e-3  # m, lambda of the damped least-squares step
DEFAULT_ITERATIONS = 8  # per grid time after the first
DEFAULT_FIRST_ITERATIONS = 200  # at the first grid time (from theta0)
DEFAULT_MAX_STEP = 0.3  # rad, longest damped least-squares step

__all__ = [
    "HERMITE_ORDER",
    "IKSolution",
    "end_effector_reference",
    "end_effector_scenario",
    "hover_tool_position",
    "ik_grid",
    "joint_reference",
    "solve_ik",
    "solve_ik_batch",
]


class IKSolution(NamedTuple):
    """Joint angles on a time grid (N times, n joints) and their exact time derivatives."""

    t: np.ndarray  # (N,) s
    derivatives: np.ndarray  # (r + 1, N, n): theta (rad), theta' (rad/s), ... theta^(r)
    residual: np.ndarray  # (N,) m, |p_ee - tool(theta)| after the iterations

    @property
    def theta(self) -> np.ndarray:
        """(N, n) rad."""
        return self.derivatives[0]


def hover_tool_position(model, nominal, theta, com, yaw):
    """Tool point (3,) m of the hover pose: roll = pitch = 0, yaw, joints theta, nominal CoM at com."""
    dtype = theta.dtype
    zero = jnp.zeros((), dtype)
    pose = jnp.concatenate([jnp.zeros(3, dtype), jnp.stack([zero, zero, jnp.asarray(yaw, dtype)]), theta])
    base = com - system_com(model, nominal, pose)
    return tool_position(model, nominal, pose.at[:3].set(base))


def ik_grid(t_start: float, t_end: float, step: float = DEFAULT_STEP, *references) -> np.ndarray:
    """Uniform times from t_start to t_end (both included, spacing <= step), plus every
    spline breakpoint of ``references`` strictly inside; a uniform time closer than step/4
    to such a breakpoint is dropped."""
    if not (math.isfinite(t_start) and math.isfinite(t_end) and t_end > t_start):
        raise ValueError(f"the IK grid needs finite t_start < t_end, got {t_start}, {t_end}")
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"the IK grid step must be a positive number of seconds, got {step}")
    grid = np.linspace(t_start, t_end, int(math.ceil((t_end - t_start) / step - 1e-9)) + 1)
    breaks = [np.asarray(b, np.float64) for b in map(_spline_breaks, references) if b is not None]
    if not breaks:
        return grid
    inner = np.unique(np.concatenate(breaks))
    inner = inner[(inner > t_start) & (inner < t_end)]
    if inner.size == 0:
        return grid
    near = np.min(np.abs(grid[:, None] - inner[None, :]), axis=1) < 0.25 * step
    near[0] = near[-1] = False
    return np.unique(np.concatenate([grid[~near], inner]))


def _spline_breaks(reference):
    if isinstance(reference, Spline):
        return reference.breaks
    if isinstance(reference, Reference):
        return reference.spline.breaks
    return None


def _pseudo_inverse_apply(J, v):
    """J^+ v for a full-rank (3, n) J (see the module docstring)."""
    n = J.shape[1]
    if n == 3:
        return jnp.linalg.solve(J, v)
    if n < 3:
        return jnp.linalg.solve(J.T @ J, J.T @ v)
    return J.T @ jnp.linalg.solve(J @ J.T, v)


def _make_problem(model, nominal):
    """(residual, jacobian, derivatives) functions for one IK problem at one grid time.

    The references enter as their Taylor coefficients at that time, ``ref_d`` (r + 1, C)
    and ``tool_d`` (r + 1, 3) (value, first, ..., r-th time derivative): the k-th
    s-derivative of e at s = 0 only reads orders up to k, so the polynomial gives the same
    derivatives as the reference itself, and one compiled solve serves every kind of
    reference (sinusoids, splines, their sums, a batch of either).
    """

    def tool(theta, ref):
        return hover_tool_position(model, nominal, theta, ref[:3], ref[3])

    def residual(theta, ref, tool_ref):
        return tool_ref[:3] - tool(theta, ref)

    def jacobian(theta, ref):
        return jax.jacfwd(tool)(theta, ref)

    def derivatives(theta, ref_d, tool_d):
        """[theta', ..., theta^(r)] of the solution through theta, order by order."""
        J = jacobian(theta, ref_d[0])
        ref_terms, tool_terms = tuple(ref_d), tuple(tool_d)
        out = []
        for k in range(1, HERMITE_ORDER + 1):
            # Along theta(t + s) = sum_{j < k} theta^(j) s^j / j! + O(s^k), the k-th
            # s-derivative of e is g_k - J theta^(k), g_k from the known orders alone.
            known = (theta, *out)

            def curve(s, known=known):
                return residual(_taylor(known, s), _taylor(ref_terms, s), _taylor(tool_terms, s))

            out.append(_pseudo_inverse_apply(J, _nth_derivative(curve, k)(jnp.zeros((), theta.dtype))))
        return out

    return residual, jacobian, derivatives


def _taylor(derivs, s):
    """sum_j derivs[j] s^j / j!."""
    return sum(d * (s**j / math.factorial(j)) for j, d in enumerate(derivs))


def _nth_derivative(g, k):
    """s -> d^k/ds^k g(s) for a function of a scalar, by nested ``jax.jvp``."""
    if k == 0:
        return g
    inner = _nth_derivative(g, k - 1)
    return lambda s: jax.jvp(inner, (s,), (jnp.ones_like(s),))[1]


def solve_ik(
    model,
    nominal,
    tool_reference,
    reference,
    times,
    theta0=None,
    *,
    damping: float = DEFAULT_DAMPING,
    iterations: int = DEFAULT_ITERATIONS,
    first_iterations: int = DEFAULT_FIRST_ITERATIONS,
    max_step: float = DEFAULT_MAX_STEP,
    tolerance: float = DEFAULT_TOLERANCE,
) -> IKSolution:
    """Joint angles on ``times`` putting the hover pose's tool at p_ee (module docstring).

    Args:
        model, nominal: the arm (``ArmModel``) and the nominal ``PhysicalParams`` (the
            controller's model: the base is placed by the nominal CoM).
        tool_reference: p_ee, anything with ``__call__(t) -> (3,)`` m (a 3-channel
            Sinusoids, Spline or Reference); differentiated along t by ``jax.jvp``.
        reference: the CoM reference, ``__call__(t)`` whose first 4 channels are x, y, z
            (m) and yaw (rad); further channels are ignored.
        times: (N,) s, strictly increasing.
        theta0: (n,) rad, the start of the first solve (default zeros).

    Raises:
        ValueError: the arm has no joints, or at some grid time the residual exceeds
            ``tolerance`` (the first such time is named) or a derivative is not finite
            (a singular configuration).
    """
    theta0 = _start_angles(model, theta0)
    times = np.asarray(times, np.float64)
    if times.ndim != 1 or times.size < 2 or np.any(np.diff(times) <= 0):
        raise ValueError("the IK times must be a 1-D strictly increasing array of at least 2 times")
    nominal = nominal.astype(jnp.float64)
    padded = jnp.asarray(_padded_times(times))
    derivs, residual = jax.device_get(
        _solve(
            model,
            iterations,
            first_iterations,
            nominal,
            _derivatives_at(HERMITE_ORDER, tool_reference, padded),
            _derivatives_at(HERMITE_ORDER, reference, padded),
            padded,
            jnp.asarray(theta0),
            jnp.asarray(damping, jnp.float64),
            jnp.asarray(max_step, jnp.float64),
        )
    )
    derivs, residual = np.asarray(derivs)[:, : times.size], np.asarray(residual)[: times.size]
    bad = ~(residual <= tolerance)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(
            f"end-effector reference out of reach at t = {times[k]:.6g} s: the tool stays "
            f"{residual[k]:.3g} m from p_ee after the inverse-kinematics iterations (tolerance {tolerance:g} m); "
            "bring the point within the arm's reach of the CoM reference (hover pose, roll = pitch = 0)"
        )
    finite = np.all(np.isfinite(derivs), axis=(0, 2))
    if not np.all(finite):
        k = int(np.argmin(finite))
        raise ValueError(
            f"inverse kinematics singular at t = {times[k]:.6g} s: the joint velocities are not finite "
            "(the tool Jacobian loses rank there)"
        )
    return IKSolution(t=times, derivatives=derivs, residual=residual)


def _start_angles(model, theta0) -> np.ndarray:
    """theta0 (n,) rad as float64 (zeros when None), for an arm with joints."""
    n = model.n_joints
    if n == 0:
        raise ValueError("inverse kinematics needs an arm with at least one joint")
    theta0 = np.zeros(n) if theta0 is None else np.asarray(theta0, np.float64)
    if theta0.shape != (n,):
        raise ValueError(f"theta0 must have {n} entries (one per joint), got shape {theta0.shape}")
    return theta0


def _padded_times(times: np.ndarray) -> np.ndarray:
    """times padded to a power of two (at least 32) by repeating the last time, so that
    grids of similar length share one compiled program."""
    size = max(32, 1 << (times.size - 1).bit_length())
    return np.concatenate([times, np.full(size - times.size, times[-1])])


def solve_ik_batch(
    model,
    nominal,
    tool_references,
    references,
    times,
    theta0=None,
    *,
    damping: float = DEFAULT_DAMPING,
    iterations: int = DEFAULT_ITERATIONS,
    first_iterations: int = DEFAULT_FIRST_ITERATIONS,
    max_step: float = DEFAULT_MAX_STEP,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_ik` for a batch of D problems on one grid, in one ``vmap``.

    ``tool_references`` and ``references`` are pytrees whose leaves have a leading axis D
    (e.g. stacked Splines or Sinusoids). Returns (derivatives (D, r + 1, N, n), residual
    (D, N)) as numpy, WITHOUT raising: the caller decides what to do with a draw whose
    residual exceeds its tolerance or whose derivatives are not finite.
    """
    theta0 = _start_angles(model, theta0)
    times = np.asarray(times, np.float64)
    padded = jnp.asarray(_padded_times(times))
    derivs, residual = jax.device_get(
        _solve_batch(
            model,
            iterations,
            first_iterations,
            nominal.astype(jnp.float64),
            _derivatives_batch(HERMITE_ORDER, tool_references, padded),
            _derivatives_batch(HERMITE_ORDER, references, padded),
            padded,
            jnp.asarray(theta0),
            jnp.asarray(damping, jnp.float64),
            jnp.asarray(max_step, jnp.float64),
        )
    )
    return np.asarray(derivs)[:, :, : times.size], np.asarray(residual)[:, : times.size]


@partial(jax.jit, static_argnums=(0, 1, 2))
def _solve_batch(model, iterations, first_iterations, nominal, tool_derivs, derivs, times, theta0, damping, max_step):
    def one(tool_d, ref_d):
        return _solve_one(model, iterations, first_iterations, nominal, tool_d, ref_d, times, theta0, damping, max_step)

    return jax.vmap(one)(tool_derivs, derivs)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _solve(model, iterations, first_iterations, nominal, tool_derivs, derivs, times, theta0, damping, max_step):
    """(derivatives (r + 1, N, n), residual (N,)): one jitted program per model, iteration
    counts and grid length; the references come as their derivatives on the grid
    (``tool_derivs`` (r + 1, N, 3), ``derivs`` (r + 1, N, C)), so any reference reuses it."""
    return _solve_one(model, iterations, first_iterations, nominal, tool_derivs, derivs, times, theta0, damping,
                      max_step)  # fmt: skip


def _solve_one(model, iterations, first_iterations, nominal, tool_derivs, derivs, times, theta0, damping, max_step):
    residual_, jacobian_, derivatives_ = _make_problem(model, nominal)

    def converge(theta, ref, tool_ref, count):
        def step(_, theta):
            e = residual_(theta, ref, tool_ref)
            J = jacobian_(theta, ref)
            dtheta = J.T @ jnp.linalg.solve(J @ J.T + damping**2 * jnp.eye(3, dtype=J.dtype), e)
            norm = jnp.linalg.norm(dtheta)
            return theta + dtheta * jnp.minimum(1.0, max_step / jnp.maximum(norm, 1e-300))

        return jax.lax.fori_loop(0, count, step, theta)

    def at(theta, ref_d, tool_d):
        d = derivatives_(theta, ref_d, tool_d)
        return jnp.stack([theta] + d), jnp.linalg.norm(residual_(theta, ref_d[0], tool_d[0]))

    # The first time from theta0 (steps only), then every time, the first included,
    # in one scan: one compiled copy of the derivatives.
    first = converge(theta0, derivs[0, 0], tool_derivs[0, 0], first_iterations)
    start = jnp.concatenate([first[None], jnp.zeros((HERMITE_ORDER, first.shape[0]), first.dtype)])

    def body(carry, row):
        d_prev, t_prev = carry
        t, ref_d, tool_d = row
        h = t - t_prev
        guess = sum(d_prev[j] * h**j / math.factorial(j) for j in range(HERMITE_ORDER + 1))
        guess = jnp.where(jnp.all(jnp.isfinite(guess)), guess, d_prev[0])
        d, r = at(converge(guess, ref_d[0], tool_d[0], iterations), ref_d, tool_d)
        return (d, t), (d, r)

    rows = (times, jnp.swapaxes(derivs, 0, 1), jnp.swapaxes(tool_derivs, 0, 1))
    _, (out, residuals) = jax.lax.scan(body, (start, times[0]), rows)
    return jnp.swapaxes(out, 0, 1), residuals


def _hermite_inverse(r: int) -> np.ndarray:
    """(2r + 2, 2r + 2): coefficients in s in [0, 1] of the degree 2r + 1 polynomial from
    [L_0..L_r, R_0..R_r], L_j = h^j y^(j)(left end), R_j = h^j y^(j)(right end)."""
    k = 2 * r + 1
    rows = [[math.factorial(j) * (m == j) for m in range(k + 1)] for j in range(r + 1)]
    rows += [[math.perm(m, j) for m in range(k + 1)] for j in range(r + 1)]
    return np.linalg.inv(np.array(rows, dtype=np.float64))


def _hermite_coefficients(times, derivs) -> np.ndarray:
    """(C, N - 1, 2r + 2) Spline coefficients from derivs (r + 1, N, C) at the times (N,)."""
    r = derivs.shape[0] - 1
    h = np.diff(times)  # (N - 1,)
    scale = h[None, :, None] ** np.arange(r + 1)[:, None, None]  # (r + 1, N - 1, 1)
    ends = np.concatenate([derivs[:, :-1] * scale, derivs[:, 1:] * scale], axis=0)  # (2r + 2, N - 1, C)
    coeffs = np.einsum("mk,kic->cim", _hermite_inverse(r), ends)
    coeffs[:, :, 0] = derivs[0, :-1].T  # the value at each interval's start, bit for bit
    return coeffs


@partial(jax.jit, static_argnums=0)
def _derivatives_at(order, reference, times):
    """(order + 1, N, C): a reference's value and time derivatives at the times."""
    return jax.vmap(lambda t: jnp.stack(reference.derivatives(t, order)), out_axes=1)(times)


@partial(jax.jit, static_argnums=0)
def _derivatives_batch(order, references, times):
    """(D, order + 1, N, C): :func:`_derivatives_at` of each of a batch of references (leading axis D)."""
    return jax.vmap(lambda reference: _derivatives_at(order, reference, times))(references)


def _reference_derivatives(reference, times, order):
    """(order + 1, N, C) derivatives of a Sinusoids / Spline / Reference at times."""
    return np.asarray(_derivatives_at(order, reference, jnp.asarray(times)))


def _first_channels(waves: Sinusoids, n_joints: int) -> Sinusoids:
    """The first 4 channels of waves, then n_joints zero channels."""
    pad = lambda a: jnp.concatenate([a[:4], jnp.zeros((n_joints,) + a.shape[1:], a.dtype)])  # noqa: E731
    return Sinusoids(*(pad(jnp.asarray(a, jnp.float64)) for a in waves))


def end_effector_reference(
    model,
    nominal,
    tool_reference,
    reference,
    t_end: float,
    t_start: float = 0.0,
    step: float = DEFAULT_STEP,
    theta0=None,
    **solver_options,
) -> tuple[Reference, IKSolution]:
    """A 4 + n channel :class:`~rise_jax.scenarios.references.Reference`: the CoM and yaw channels of
    ``reference`` and joint channels from inverse kinematics of ``tool_reference``.

    ``reference`` is a Sinusoids or Reference with at least 4 channels (x, y, z, yaw; its
    joint channels, if any, are replaced). The grid is :func:`ik_grid` (t_start, t_end,
    step, plus the inputs' spline breakpoints); ``solver_options`` go to :func:`solve_ik`.
    Returns the reference and the grid solution.
    """
    times = ik_grid(t_start, t_end, step, tool_reference, reference)
    solution = solve_ik(model, nominal, tool_reference, reference, times, theta0, **solver_options)
    return joint_reference(reference, times, solution.derivatives), solution


def joint_reference(reference, times, derivatives) -> Reference:
    """The 4 + n channel Reference of :func:`end_effector_reference` from a grid solution:
    ``reference``'s CoM and yaw channels, joints the Hermite polynomials through
    ``derivatives`` (r + 1, N, n) at ``times`` (N,)."""
    n = derivatives.shape[-1]
    waves = reference.sinusoids if isinstance(reference, Reference) else reference
    channels = np.zeros((HERMITE_ORDER + 1, times.size, 4 + n))
    channels[:, :, 4:] = derivatives
    if isinstance(reference, Reference):
        channels[:, :, :4] = _reference_derivatives(reference.spline, times, HERMITE_ORDER)[:, :, :4]
    spline = Spline(breaks=jnp.asarray(times), coeffs=jnp.asarray(_hermite_coefficients(times, channels)))
    return Reference(sinusoids=_first_channels(waves, n), spline=spline)


def end_effector_scenario(
    model, nominal, tool_reference, scenario: Scenario, duration: float, **options
) -> tuple[Scenario, IKSolution]:
    """``scenario`` with its joint channels from inverse kinematics of ``tool_reference``
    over [0, duration] (:func:`end_effector_reference`); the disturbance is unchanged."""
    reference, solution = end_effector_reference(
        model, nominal, tool_reference, scenario.reference, duration, **options
    )
    return Scenario(reference=reference, disturbance=scenario.disturbance), solution
