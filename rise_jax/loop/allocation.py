"""Control allocation: the controller's [T; tau_x; tau_y; tau_z] -> rotor thrusts within bounds.

:func:`allocate` is PX4's sequential desaturation with airmode disabled (``MC_AIRMODE = 0``;
PX4-Autopilot, ``src/lib/control_allocation/control_allocation/
ControlAllocationSequentialDesaturation.cpp``: ``mixAirmodeDisabled``, ``mixYaw``,
``desaturateActuators``, ``computeDesaturationGain``), written in physical units:

1. f = B [T; tau_x; tau_y; 0], B = pinv(control matrix) (r, 4) (:attr:`Rotors.allocation_matrix`);
2. desaturate along B's thrust column, only ever reducing the thrust;
3. desaturate along the roll column, then along the pitch column;
4. add the yaw: f += B[:, 3] tau_z; desaturate along the yaw column with every upper bound
   raised by 15 % of the thrust range (PX4's ``MINIMUM_YAW_MARGIN``: some yaw authority
   is kept at full thrust), then along the thrust column with the true bounds, reducing only;
5. clip to [thrust_min, thrust_max] (PX4 clips the setpoints after allocating as well).

Since control_matrix @ B = I, a step along column j of B changes command component j alone:
each pass gives up some of one axis and leaves the others as they were. Hence the priority:
thrust is lowered to make room for roll and pitch, but never raised; roll, then pitch, give
way only where lowering the thrust cannot help (rotors below their minimum); yaw gets the
room left, plus the 15 % margin, which is paid for by lowering the thrust once more.

How others prioritise: ArduPilot (``AP_MotorsMatrix::output_armed_stabilizing``) mixes roll
and pitch first, limits yaw to the room left (but at least ``MOT_YAW_HEADROOM``), then moves
the throttle -- down, or up towards hover -- to fit them; only if roll, pitch and yaw alone
overflow the range are all three scaled down together. Betaflight (``mixer.c``) mixes roll,
pitch and yaw together (yaw first limited by ``pidsum_limit_yaw``), shifts the throttle to
make room (without airmode only at high throttle), and scales all three torques down by one
factor when their spread exceeds the range, so there is no order among them. This project
uses PX4's: its passes are explicit, one axis each, piecewise linear in the command (a
defined gradient almost everywhere, no search), and with airmode off the thrust is not
raised to make room for the torques, so the vehicle does not climb to hold its attitude.

Where this differs from PX4: thrusts are newtons, not PX4's normalised [0, 1] outputs; the
two agree for rotors of equal maximum thrust (PX4's pseudo-inverse is otherwise weighted by
each rotor's maximum thrust). Like PX4's, the allocation is exact only where no pass has work to do
(:func:`allocates_exactly`), which is less than every reachable command: the yaw-free mix
of step 1 may saturate a rotor that the yaw would have brought back (the thrust is then
lowered anyway), and with more than 4 rotors a command may need thrusts off the
pseudo-inverse's minimum-norm solution, which neither looks for.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from rise_jax.robot.rotors import Rotors

# PX4's ControlAllocationSequentialDesaturation.hpp: MINIMUM_YAW_MARGIN = 0.15f.
MINIMUM_YAW_MARGIN = 0.15
# computeDesaturationGain skips rotors whose desaturation-vector entry is below 0.2 in size
# (a weak rotor would ask for a large gain). PX4 tests it on its normalised matrix, whose
# columns have their largest entries near 1; here the columns carry units (1 for thrust,
# 1/m for the torques, ~1 / (r k_m) for yaw), so the same threshold is taken relative to
# each column's largest entry. For the presets the two agree: a column's entries are zero
# or at least 0.38 of its largest.
WEAK_ROTOR_FRACTION = 0.2



def allocate(rotors: Rotors, command):
    """Rotor thrusts (r,) N for ``command`` = [T N; tau_x, tau_y, tau_z N m] (body frame).

    Pure jnp: jits, vmaps, differentiates (piecewise linear in the command). The result is
    in the command's dtype and always within [thrust_min, thrust_max].
    """
    command = jnp.asarray(command)
    if not jnp.issubdtype(command.dtype, jnp.floating):
        command = command.astype(float)
    dtype = command.dtype
    mix = rotors.allocation_matrix  # (r, 4) NumPy: columns thrust, roll, pitch, yaw
    thrust, roll, pitch, yaw = mix.T
    lower = jnp.asarray(rotors.thrust_min, dtype)
    upper = jnp.asarray(rotors.thrust_max, dtype)
    yaw_upper = jnp.asarray(rotors.thrust_max + MINIMUM_YAW_MARGIN * (rotors.thrust_max - rotors.thrust_min), dtype)

    f = jnp.asarray(mix[:, :3], dtype) @ command[:3]
    f = desaturate(f, thrust, lower, upper, reduce_only=True)
    f = desaturate(f, roll, lower, upper)
    f = desaturate(f, pitch, lower, upper)
    f = f + jnp.asarray(yaw, dtype) * command[3]
    f = desaturate(f, yaw, lower, yaw_upper)
    f = desaturate(f, thrust, lower, upper, reduce_only=True)
    return jnp.clip(f, lower, upper)


def desaturate(f, column: np.ndarray, lower, upper, reduce_only=False):
    """PX4's ``desaturateActuators``: f + g1 v, then + g2 v with g2 half the gain left, (r,).

    Args:
        f: (r,) thrusts. column: (r,) the desaturation vector v, a constant (a column of B).
        lower, upper: (r,) bounds.
        reduce_only: PX4's ``increase_only`` (on its negative NED thrust column): when the
            first gain would move along +v (raise the thrust, for the thrust column),
            neither pass is applied. As in PX4 the half pass is applied whatever its sign:
            where the first step pushed rotors past the opposite bounds, it splits the
            excess between the two sides.
    """
    vector = jnp.asarray(column, f.dtype)
    gain = desaturation_gain(f, column, lower, upper)
    if reduce_only:
        skip = gain > 0
        gain = jnp.where(skip, 0.0, gain)
    f = f + gain * vector
    half = 0.5 * desaturation_gain(f, column, lower, upper)
    if reduce_only:
        half = jnp.where(skip, 0.0, half)
    return f + half * vector


def desaturation_gain(f, column: np.ndarray, lower, upper):
    """PX4's ``computeDesaturationGain``: k_min + k_max over the saturated, strong rotors, ().

    For rotor i outside its bounds, k_i = (bound - f_i) / v_i is the step along v that
    brings it back; k_min <= 0 <= k_max are the extreme k_i (0 if none). Their sum is the
    step that splits the remaining excess between the two sides. Rotors with
    |v_i| < 0.2 max |v| take no part (:data:`WEAK_ROTOR_FRACTION`).
    """
    column = np.asarray(column, np.float64)
    strong = np.abs(column) >= WEAK_ROTOR_FRACTION * np.max(np.abs(column))
    inverse = jnp.asarray(np.where(strong, 1.0 / np.where(strong, column, 1.0), 0.0), f.dtype)  # NumPy, no 1/0
    outside = jnp.maximum(lower - f, 0.0) - jnp.maximum(f - upper, 0.0)  # (r,) bound - f, 0 within
    k = outside * inverse
    return jnp.minimum(jnp.min(k), 0.0) + jnp.maximum(jnp.max(k), 0.0)


def delivered(rotors: Rotors, thrusts):
    """[T; tau_x; tau_y; tau_z] (4,) the thrusts (r,) produce: control matrix @ thrusts."""
    return jnp.asarray(rotors.control_matrix(), thrusts.dtype) @ thrusts


def body_wrench(rotors: Rotors, thrusts):
    """(force (3,) N, torque (3,) N m about the base CoM), body frame, of the thrusts (r,)."""
    wrench = jnp.asarray(rotors.wrench_matrix(), thrusts.dtype) @ thrusts
    return wrench[:3], wrench[3:]


def allocates_exactly(rotors: Rotors, command, tolerance=1e-9):
    """Whether :func:`allocate` is sure to deliver ``command`` (4,) exactly, a bool ().

    It is where no pass has anything to do: the minimum-norm thrusts of the command with and
    without its yaw, B c and B [T; tau_x; tau_y; 0], both lie within the bounds (to
    ``tolerance`` N). This is narrower than reachable: the yaw-free mix may saturate a rotor
    that the yaw would have brought back (PX4 then lowers the thrust as well), and with more
    than 4 rotors a command may need thrusts off the minimum-norm solution.
    """
    command = jnp.asarray(command)
    mix = jnp.asarray(rotors.allocation_matrix, command.dtype)
    full = mix @ command
    mixes = jnp.stack([full, full - mix[:, 3] * command[3]])
    return jnp.all((mixes >= rotors.thrust_min - tolerance) & (mixes <= rotors.thrust_max + tolerance))
