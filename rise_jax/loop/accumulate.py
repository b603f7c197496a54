"""A rollout's metrics, accumulated step by step inside the scan (:class:`Metrics`).

The rollout hands every control step's signals to :func:`accumulate` (running sums,
maxima and minima, so nothing per step is stored when the trajectory is not recorded)
and turns the sums into :class:`Metrics` once at the end (:func:`finish`). Sums use
``where()``, not a product with 0/1 weights, so a NaN of a dead step cannot leak in.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Metrics(NamedTuple):
    """Per-rollout results (arrays, so they vmap). Errors: actual - desired."""

    status: jnp.ndarray  # () int32, index into STATUS_NAMES
    failure_step: jnp.ndarray  # () int32, control step of failure, -1 if none
    rms_position_error: jnp.ndarray  # (3,) m, whole-system CoM vs p_d
    rms_base_position_error: jnp.ndarray  # (3,) m, base vs p_d
    rms_attitude_error: jnp.ndarray  # (3,) rad, phi vs phi_d (roll/pitch_d from eq. (9))
    rms_joint_error: jnp.ndarray  # (n,) rad
    final_rms_position_error: jnp.ndarray  # (3,) over the final window
    final_rms_base_position_error: jnp.ndarray  # (3,)
    final_rms_attitude_error: jnp.ndarray  # (3,)
    final_rms_joint_error: jnp.ndarray  # (n,)
    max_abs_position_error: jnp.ndarray  # (3,) m
    min_thrust: jnp.ndarray  # () N
    max_thrust: jnp.ndarray  # () N
    tracking_cost: jnp.ndarray  # () time integral of the squared CoM, attitude and joint errors
    integrated_squared_error: jnp.ndarray  # (9 + n,) int e^2 dt: CoM (3), base (3), attitude (3), joints (n)
    integrated_squared_effort: jnp.ndarray  # (4 + n,) int (u - u_hover)^2 dt, u_hover = [m_L_hat g; 0]
    peak_abs_input: jnp.ndarray  # (4 + n,) max |u| (commanded)
    saturation_time: jnp.ndarray  # (4 + n,) s spent with the command outside the [limits]
    # int over the good steps (the failing one included) of the squared excursions past the
    # safety margins, each normalised to 1 at the failure boundary (s):
    # [relu(T_m - T) / T_m, relu(|roll| - a_m) / (pi/2 - a_m), relu(|pitch| - a_m) / (pi/2 - a_m)]^2
    safety_violation: jnp.ndarray  # (3,)
    completed_fraction: jnp.ndarray  # () fraction of the horizon simulated before a failure (1: none)
    # The controller tracks its own CoM estimate p_hat_c (nominal parameters, estimated q):
    # p_hat_c - p_d is the error gains can reduce; p_c - p_hat_c is an offset set by the
    # plant's parameters, the arm's pose and the state estimate that no gain removes.
    rms_com_estimate_error: jnp.ndarray  # (3,) m, p_hat_c - p_d
    final_rms_com_estimate_error: jnp.ndarray  # (3,) over the final window
    final_rms_com_offset: jnp.ndarray  # (3,) m, p_c - p_hat_c over the final window
    integrated_squared_com_estimate_error: jnp.ndarray  # (3,) int (p_hat_c - p_d)^2 dt
    # Tool point (the model's [tool]): its true world position against where it would be
    # with the arm, attitude and CoM on their references (the nominal model's kinematics).
    rms_ee_error: jnp.ndarray  # (3,) m
    final_rms_ee_error: jnp.ndarray  # (3,) m over the final window
    integrated_squared_ee_error: jnp.ndarray  # (3,) m^2 s, int (tool - tool on the reference)^2 dt
    # Rotors (zero when the loop has the ideal [T; tau] actuator):
    rotor_limit_time: jnp.ndarray  # () s with any rotor's thrust setpoint at its minimum or maximum
    peak_rotor_command: jnp.ndarray  # () N, the largest thrust setpoint of any rotor
    # [T; tau_phi] commanded minus what the allocated thrusts produce: the part of the
    # command the rotors could not deliver (N, N m, N m, N m).
    rms_undelivered_command: jnp.ndarray  # (4,)
    max_undelivered_command: jnp.ndarray  # (4,) largest |commanded - delivered|


class StepSignals(NamedTuple):
    """What one control step contributes (the state before integration, the input from it)."""

    u: jnp.ndarray  # (4 + n,) command
    err: jnp.ndarray  # (9 + n,) true CoM, base, attitude, joint errors
    err_hat: jnp.ndarray  # (9,) [p_hat_c - p_d, p_c - p_hat_c, tool - tool_d]
    roll_pitch: jnp.ndarray  # (2,) rad
    rotor_setpoint: jnp.ndarray  # (r,) N
    undelivered: jnp.ndarray  # (4,)


class Sums(NamedTuple):
    effort: jnp.ndarray  # (4 + n,) sum of (u - u_hover)^2
    peak_input: jnp.ndarray  # (4 + n,)
    saturated: jnp.ndarray  # (4 + n,) steps outside the limits
    squares: jnp.ndarray  # (3 + 3 + 3 + n,) position, base, attitude, joints
    final_squares: jnp.ndarray
    count: jnp.ndarray
    final_count: jnp.ndarray
    max_abs_position: jnp.ndarray  # (3,)
    min_thrust: jnp.ndarray
    max_thrust: jnp.ndarray
    safety: jnp.ndarray  # (3,) sum of the squared normalised margin excursions
    estimate_squares: jnp.ndarray  # (9,) [p_hat_c - p_d, p_c - p_hat_c, tool - tool_d]^2
    final_estimate_squares: jnp.ndarray  # (9,)
    rotor_limited: jnp.ndarray  # () steps with a rotor at a limit
    peak_rotor: jnp.ndarray  # ()
    undelivered_squares: jnp.ndarray  # (4,)
    max_undelivered: jnp.ndarray  # (4,)


class Judge(NamedTuple):
    """Static pieces the sums need (closed over by the rollout)."""

    lower: jnp.ndarray  # (4 + n,) the model's [limits]
    upper: jnp.ndarray
    hover: jnp.ndarray  # (4 + n,) [m_L_hat g; 0]
    thrust_margin: jnp.ndarray  # () N
    tilt_margin: float  # rad
    rotor_min: jnp.ndarray  # (r,) N
    rotor_max: jnp.ndarray  # (r,) N


def initial_sums(n: int, n_rotors: int, dtype) -> Sums:
    n_err, n_in = 9 + n, 4 + n
    zeros = lambda k: jnp.zeros(k, dtype)  # noqa: E731
    return Sums(
        effort=zeros(n_in), peak_input=zeros(n_in), saturated=zeros(n_in),
        squares=zeros(n_err), final_squares=zeros(n_err), count=zeros(()), final_count=zeros(()),
        max_abs_position=zeros(3), min_thrust=jnp.full((), jnp.inf, dtype), max_thrust=jnp.full((), -jnp.inf, dtype),
        safety=zeros(3), estimate_squares=zeros(9), final_estimate_squares=zeros(9),
        rotor_limited=zeros(()), peak_rotor=zeros(()), undelivered_squares=zeros(4), max_undelivered=zeros(4),
    )  # fmt: skip


def accumulate(sums: Sums, x: StepSignals, judge: Judge, ok, live, final) -> Sums:
    """The sums after one step. ``ok``: the rollout had not failed before this step;
    ``live``: it does not fail at it; ``final``: live and inside the final window."""
    dtype = x.u.dtype
    u = x.u
    weight = live.astype(dtype)
    outside = ((u < judge.lower) | (u > judge.upper)).astype(dtype)
    # The failing step counts too: its state q is still good and its command (or the
    # state it leads to) is what the margins warn about.
    excursion = margin_excursion(u[0], x.roll_pitch, judge.thrust_margin, judge.tilt_margin)
    safety = jnp.where(ok & jnp.all(jnp.isfinite(excursion)), sums.safety + excursion**2, sums.safety)
    commanded = ok & jnp.isfinite(u[0])
    add = lambda total, v, on=live: jnp.where(on, total + v, total)  # noqa: E731
    peak = lambda total, v: jnp.where(live, jnp.maximum(total, v), total)  # noqa: E731
    at_limit = jnp.any((x.rotor_setpoint <= judge.rotor_min) | (x.rotor_setpoint >= judge.rotor_max))
    return Sums(
        effort=add(sums.effort, (u - judge.hover) ** 2),
        peak_input=peak(sums.peak_input, jnp.abs(u)),
        saturated=add(sums.saturated, outside),
        squares=add(sums.squares, x.err**2),
        final_squares=add(sums.final_squares, x.err**2, final),
        count=sums.count + weight,
        final_count=sums.final_count + final.astype(dtype),
        max_abs_position=peak(sums.max_abs_position, jnp.abs(x.err[:3])),
        # The failing step's command counts: a non-positive thrust is the failure.
        min_thrust=jnp.where(commanded, jnp.minimum(sums.min_thrust, u[0]), sums.min_thrust),
        max_thrust=jnp.where(commanded, jnp.maximum(sums.max_thrust, u[0]), sums.max_thrust),
        safety=safety,
        estimate_squares=add(sums.estimate_squares, x.err_hat**2),
        final_estimate_squares=add(sums.final_estimate_squares, x.err_hat**2, final),
        rotor_limited=add(sums.rotor_limited, at_limit.astype(dtype)),
        peak_rotor=peak(sums.peak_rotor, jnp.max(x.rotor_setpoint, initial=0.0)),
        undelivered_squares=add(sums.undelivered_squares, x.undelivered**2),
        max_undelivered=peak(sums.max_undelivered, jnp.abs(x.undelivered)),
    )


def margin_excursion(thrust, roll_pitch, thrust_margin, tilt_margin):
    """(3,) excursions past the safety margins, 0 inside them and 1 at the failure boundary."""
    low_thrust = jax.nn.relu(thrust_margin - thrust) / thrust_margin
    tilt = jax.nn.relu(jnp.abs(roll_pitch) - tilt_margin) / (jnp.pi / 2 - tilt_margin)
    return jnp.concatenate([low_thrust[None], tilt])


def finish(sums: Sums, status, fail_step, n, period, n_steps) -> Metrics:
    """Metrics from the sums at the end of the horizon."""
    rms = jnp.sqrt(sums.squares / jnp.maximum(sums.count, 1.0))
    final = jnp.sqrt(sums.final_squares / jnp.maximum(sums.final_count, 1.0))
    estimate = jnp.sqrt(sums.estimate_squares / jnp.maximum(sums.count, 1.0))
    final_estimate = jnp.sqrt(sums.final_estimate_squares / jnp.maximum(sums.final_count, 1.0))
    parts = lambda v: (v[:3], v[3:6], v[6:9], v[9 : 9 + n])  # noqa: E731
    cost = period * (jnp.sum(sums.squares[:3]) + jnp.sum(sums.squares[6:]))
    return Metrics(
        status,
        fail_step,
        *parts(rms),
        *parts(final),
        sums.max_abs_position,
        # No finite command at all (NaN at step 0): NaN, not +-inf.
        jnp.where(jnp.isfinite(sums.min_thrust), sums.min_thrust, jnp.nan),
        jnp.where(jnp.isfinite(sums.max_thrust), sums.max_thrust, jnp.nan),
        cost,
        period * sums.squares,
        period * sums.effort,
        sums.peak_input,
        period * sums.saturated,
        period * sums.safety,
        sums.count / n_steps,
        estimate[:3],
        final_estimate[:3],
        final_estimate[3:6],
        period * sums.estimate_squares[:3],
        estimate[6:9],
        final_estimate[6:9],
        period * sums.estimate_squares[6:9],
        period * sums.rotor_limited,
        sums.peak_rotor,
        jnp.sqrt(sums.undelivered_squares / jnp.maximum(sums.count, 1.0)),
        sums.max_undelivered,
    )
