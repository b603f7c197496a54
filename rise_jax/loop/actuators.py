"""Actuators: the controller's command u = [T; tau_phi; tau_theta] -> what the plant feels.

An actuator is a set of pure functions over its own state (:class:`ActuatorState`, the
rotor thrusts and joint torques at the start of a control period):

* ``setpoint(params, u)``  once per control period: the rotor thrust setpoints (the
  allocation of [T; tau_phi] to the rotors, :func:`rise_jax.loop.allocation.allocate`) and
  the joint torque setpoints (clipped to the model's joint torque limits);
* ``plant_input(params, state, setpoint, s, q, qd)`` inside every RK4 stage, ``s`` seconds
  into the period: ``(u, extra)``, the input of eq. (1) and an extra generalised force
  (the lateral force of tilted rotors), both evaluated on the actuator's exact response;
* ``advance(params, state, setpoint, h)``: the state ``h`` seconds later.

**Motor lag.** Each rotor's thrust and (optionally) each joint's torque follow its
setpoint through a first-order lag, f' = (f_sp - f) / tau, with tau_up while the setpoint
is above the thrust and tau_down below it. The setpoint is held over the control period
(zero-order hold), so f moves monotonically towards it without crossing and one time
constant applies for the whole period: the response is the exact exponential
f(s) = f_sp + (f0 - f_sp) exp(-s / tau). The plant evaluates it at its RK4 stage times, so
the lag is plant state integrated without the stiffness an explicit RK4 step would meet
for a tau near the step, and tau = 0 is the instantaneous actuator exactly.

**Joint speed limit.** A joint motor with stall torque tau_max and no-load speed w_max
(the linear torque-speed curve of a DC motor) can give at most tau_max (1 - w / w_max) in
the direction of its motion w and tau_max against it: the applied torque is clipped to
[-tau_max min(1, 1 + w / w_max), tau_max min(1, 1 - w / w_max)]. Past w_max it brakes.

The ideal actuator has no state and no dynamics: u goes to the plant as it is, or clipped
to the model's [limits] when ``clip`` is set -- today's plant, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from rise_jax.loop.allocation import allocate, body_wrench
from rise_jax.physics.kinematics import euler_zyx_matrix


class ActuatorParams(NamedTuple):
    """Traced actuator parameters (a Monte Carlo may draw them per draw)."""

    rotor_time_constant_up: jnp.ndarray  # (r,) s
    rotor_time_constant_down: jnp.ndarray  # (r,) s
    joint_time_constant: jnp.ndarray  # () s, 0: no lag


class ActuatorState(NamedTuple):
    rotor_thrust: jnp.ndarray  # (r,) N, actual thrusts at the start of the period
    joint_torque: jnp.ndarray  # (n,) N m, actual joint torques (the lagged ones)


class Setpoint(NamedTuple):
    rotor_thrust: jnp.ndarray  # (r,) N, allocated thrust setpoints
    joint_torque: jnp.ndarray  # (n,) N m, joint torque setpoints (clipped)
    delivered: jnp.ndarray  # (4,) [T; tau_phi] the setpoints produce (control matrix x thrusts)


@dataclass(frozen=True, eq=False)
class Actuator:
    """The loop's actuator part (static structure; parameters are traced).

    Attributes:
        rotors: a :class:`rise_jax.robot.rotors.Rotors`, or None for the ideal [T; tau] actuator.
        clip: the ideal actuator clips u to the model's [limits] (``SimSettings.saturate``).
        joint_lag: joints follow their torque setpoints through a first-order lag.
        joint_speed_limit: rad/s, no-load joint speed of the torque-speed curve (inf: none).
    """

    model: object
    rotors: object = None
    clip: bool = False
    joint_lag: bool = False
    joint_speed_limit: float = float("inf")

    @property
    def ideal(self) -> bool:
        return self.rotors is None and not self.joint_lag and not np.isfinite(self.joint_speed_limit)

    @property
    def n_rotors(self) -> int:
        return 0 if self.rotors is None else self.rotors.count

    def default_params(self, dtype=jnp.float64) -> ActuatorParams:
        r = self.rotors
        up = np.zeros(0) if r is None else r.time_constant_up
        down = np.zeros(0) if r is None else r.time_constant_down
        return ActuatorParams(jnp.asarray(up, dtype), jnp.asarray(down, dtype), jnp.zeros((), dtype))

    # --- once per control period ---------------------------------------------------------

    def setpoint(self, params: ActuatorParams, u) -> Setpoint:
        model = self.model
        lower, upper = jnp.asarray(model.input_lower, u.dtype), jnp.asarray(model.input_upper, u.dtype)
        if self.rotors is None:
            applied = jnp.clip(u, lower, upper) if self.clip else u
            return Setpoint(jnp.zeros(0, u.dtype), applied[4:], applied[:4])
        thrusts = allocate(self.rotors, u[:4])
        control = jnp.asarray(self.rotors.control_matrix(), u.dtype)
        # Joint torques are limited by the joint motors whatever the realism profile says.
        return Setpoint(thrusts, jnp.clip(u[4:], lower[4:], upper[4:]), control @ thrusts)

    def init(self, params: ActuatorParams, setpoint: Setpoint) -> ActuatorState:
        """At rest on the first setpoint (the vehicle starts in steady flight)."""
        return ActuatorState(setpoint.rotor_thrust, setpoint.joint_torque)

    def advance(self, params: ActuatorParams, state: ActuatorState, setpoint: Setpoint, h) -> ActuatorState:
        """The state ``h`` seconds into the period (its end, h = the control period)."""
        thrust, torque = self._response(params, state, setpoint, h)
        return ActuatorState(thrust, torque)

    # --- inside the plant's RK4 stages ---------------------------------------------------

    def plant_input(self, params: ActuatorParams, state: ActuatorState, setpoint: Setpoint, s, q, qd):
        """(u for eq. (1), extra generalised force or None) ``s`` seconds into the period."""
        thrust, torque = self._response(params, state, setpoint, s)
        torque = self._speed_limited(torque, qd[6:])
        if self.rotors is None:
            return jnp.concatenate([setpoint.delivered, torque]), None
        force, moment = body_wrench(self.rotors, thrust)
        u = jnp.concatenate([force[2:], moment, torque])
        lateral = euler_zyx_matrix(q[3:6]) @ force.at[2].set(0.0)  # tilted rotors' in-plane force, world
        extra = jnp.concatenate([lateral, jnp.zeros(3 + self.model.n_joints, q.dtype)])
        return u, extra

    def _response(self, params, state, setpoint, s):
        thrust = setpoint.rotor_thrust
        if self.rotors is not None:
            tau = jnp.where(setpoint.rotor_thrust > state.rotor_thrust, params.rotor_time_constant_up,
                            params.rotor_time_constant_down)  # fmt: skip
            thrust = _lag(state.rotor_thrust, setpoint.rotor_thrust, tau, s)
        torque = setpoint.joint_torque
        if self.joint_lag:
            torque = _lag(state.joint_torque, setpoint.joint_torque, params.joint_time_constant, s)
        return thrust, torque

    def _speed_limited(self, torque, joint_rate):
        if not np.isfinite(self.joint_speed_limit):
            return torque
        t_max = jnp.asarray(self.model.input_upper[4:], torque.dtype)
        ratio = joint_rate / self.joint_speed_limit
        return jnp.clip(torque, -t_max * jnp.minimum(1.0, 1.0 + ratio), t_max * jnp.minimum(1.0, 1.0 - ratio))


def _lag(start, target, tau, s):
    """Exact first-order response ``s`` seconds after a step of the setpoint to ``target``.

    tau = 0 is instantaneous; where() keeps the gradient of the other branch finite.
    """
    positive = tau > 0
    decay = jnp.where(positive, jnp.exp(-s / jnp.where(positive, tau, 1.0)), 0.0)
    return target + (start - target) * decay

