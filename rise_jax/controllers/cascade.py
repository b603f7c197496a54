"""The control structure all three controllers share (seed section III-A).

The plant is split by eq. (4)-(8) into the underactuated channels q_u = p_c[0:2] and the
fully actuated channels q_f = [p_c[2]; phi; theta]. Each controller supplies one
*channel law* per subsystem; this module does everything around the laws:

1. evaluate the nominal model -- the plant's own :func:`decoupled_form` with NOMINAL
   parameters -- at the measured state (the controller never sees the true parameters,
   so even its CoM estimate carries the model error, as the paper notes);
2. u-law -> virtual input u_u = T_bar Psi Phi_d (eq. (7a), (8));
3. f-law, z row first -> T_bar (the first row of B_f^{-1} is [1, 0], so T_bar depends
   on the z channel only);
4. desired roll/pitch from u_u and T_bar by eq. (9), passed through a second-order
   command filter for their first and second derivatives (the paper does not say how
   phi_d' and phi_d'' are obtained; see README);
5. f-law on all channels -> u_bar = [T_bar; tau_phi; tau_theta]; T = T_bar / (b3^T R b3).

A channel law works in "force" coordinates of its subsystem, M a + C = B u_bar + d:

    u_bar = B^{-1} (C + M a + force_extra) + input_extra

where the law picks the reference acceleration a, the extra generalised force and an
extra term added directly to the input (RISE adds its u_r there, eq. (10)-(12)).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax.numpy as jnp
import numpy as np

from rise_jax.physics.decoupled import decoupled_form


@dataclass(frozen=True)
class ControlSettings:
    """Static controller settings (resolved in Python before tracing)."""

    dt: float = 1e-3  # s, control period (zero-order hold in between)
    sign: str = "exact"  # "exact": jnp.sign; "smooth": tanh(x / sign_eps), for gradients
    sign_eps: float = 1e-2  # smoothing width of the smooth sign (units of the signal)
    filter_wn: float = 100.0  # rad/s, natural frequency of the roll/pitch command filter
    filter_zeta: float = 1.0  # damping ratio of the command filter
    # Desired roll/pitch fed to the attitude channels: "filtered" = the filter's x1 (lags
    # eq. (9) by ~2 zeta / wn), "raw" = eq. (9) itself, the filter giving only x2 and x2';
    # "auto" = the controller's own choice: raw where its virtual input is continuous
    # (RISE: sgn only inside the integral; DOB), filtered where it jumps (ASMC's K sgn(s)).
    attitude_reference: str = "auto"

    def __post_init__(self):
        if self.attitude_reference not in ("auto", "filtered", "raw"):
            raise ValueError(f"attitude_reference must be 'auto', 'filtered' or 'raw', got {self.attitude_reference!r}")
        if self.sign not in ("exact", "smooth"):
            raise ValueError(f"sign must be 'exact' or 'smooth', got {self.sign!r}")
        for name in ("dt", "sign_eps", "filter_wn", "filter_zeta"):
            value = getattr(self, name)
            if not 0 < value < float("inf"):  # rejects nan and inf too
                raise ValueError(f"{name} must be a finite positive number, got {value}")


def make_sign(settings: ControlSettings, eps=None) -> Callable:
    """The one sign switch used by RISE and by every baseline with a sign term.

    ``eps`` (a number or a traced scalar) replaces ``settings.sign_eps`` as the smooth
    sign's width, so a tuner can anneal it inside one compiled program; with the exact
    sign it is an error.
    """
    if settings.sign == "exact":
        if eps is not None:
            raise ValueError("a smooth-sign width was given, but the controller uses the exact sign")
        return jnp.sign
    if eps is None:
        eps = settings.sign_eps
        return lambda x: jnp.tanh(x / eps)
    return lambda x: jnp.tanh(x / jnp.asarray(eps, x.dtype))


class Channel(NamedTuple):
    """One subsystem's signals at one control step (k = 2 for u, 4 + n for f)."""

    q: jnp.ndarray  # (k,) measured configuration of the channel
    qd: jnp.ndarray  # (k,) its rate
    q_d: jnp.ndarray  # (k,) desired
    qd_d: jnp.ndarray  # (k,)
    qdd_d: jnp.ndarray  # (k,)
    mass: jnp.ndarray  # (k, k) nominal M of the channel (m_L I_2 for u; M_f for f)
    bias: jnp.ndarray  # (k,) nominal C (0 for u; C_f for f)
    input_matrix: jnp.ndarray  # (k, k) nominal B (I_2 for u; B_f for f)
    input_inverse: jnp.ndarray | None  # (k, k) B^{-1} (None: B is the identity, the u channel)

    @property
    def e1(self):
        """e_1 = q_d - q (section III-B)."""
        return self.q_d - self.q

    @property
    def e1_dot(self):
        return self.qd_d - self.qd


class LawOutput(NamedTuple):
    accel: jnp.ndarray  # (k,) reference acceleration a
    force_extra: jnp.ndarray  # (k,) added to C + M a before B^{-1}
    input_extra: jnp.ndarray  # (k,) added after B^{-1}


class ChannelLaw(NamedTuple):
    """A controller's law for one subsystem: pure functions of (gains, state, channel).

    init(gains, channel) -> state
    output(gains, state, channel, sign) -> LawOutput
    update(gains, state, channel, applied_force, sign, dt) -> state   (after the input is known)
    """

    init: Callable
    output: Callable
    update: Callable


class CascadeState(NamedTuple):
    law_u: object  # state of the underactuated law
    law_f: object  # state of the fully actuated law
    attitude: jnp.ndarray  # (2,) rad, command-filter state x1 (filtered roll_d, pitch_d)
    attitude_rate: jnp.ndarray  # (2,) rad/s, command-filter state x2


class ControlLog(NamedTuple):
    """What a step reports besides the input (for metrics and plots)."""

    q_f_desired: jnp.ndarray  # (4 + n,) [p_c,d z; roll_d; pitch_d; yaw_d; theta_d]
    attitude_raw: jnp.ndarray  # (2,) roll_d, pitch_d from eq. (9) before filtering
    com_estimate: jnp.ndarray  # (3,) the controller's (nominal) CoM estimate
    virtual_input: jnp.ndarray  # (2,) u_u
    thrust_bar: jnp.ndarray  # () T_bar


def attitude_from_virtual_input(u_u, thrust_bar, yaw):
    """Desired roll and pitch from the virtual input, eq. (9).

    From u_u = T_bar Psi Phi_d with Psi^{-1} = Psi, Phi_d = [tan pitch_d; tan roll_d / cos pitch_d].
    The printed eq. (9) divides by T; since u_u carries T_bar = (b3^T R b3) T, the map that
    inverts it divides by T_bar (identical at level attitude).
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    pitch = jnp.arctan((c * u_u[0] + s * u_u[1]) / thrust_bar)
    roll = jnp.arctan(jnp.cos(pitch) * (s * u_u[0] - c * u_u[1]) / thrust_bar)
    return jnp.stack([roll, pitch])


def command_filter_matrices(settings: ControlSettings):
    """Exact zero-order-hold discretisation of x1' = x2, x2' = -2 z wn x2 - wn^2 (x1 - r)."""
    wn, zeta, dt = settings.filter_wn, settings.filter_zeta, settings.dt
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    b = np.array([0.0, wn**2])
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2] = a * dt, b * dt
    phi = small_expm(aug)
    return phi[:2, :2], phi[:2, 2]


def small_expm(a: np.ndarray) -> np.ndarray:
    """e^a of a small matrix (numpy): the Taylor series of a / 2^s, with ||a / 2^s||_inf <= 1/2, squared s times.

    Twenty terms leave a truncation below 1e-24, so the result is scipy.linalg.expm's to
    rounding (tests/test_fast_start.py); numpy only, because every controller builds its
    filter and importing scipy.linalg costs a command 0.4 s of its start.
    """
    a = np.asarray(a, dtype=np.float64)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = int(np.ceil(np.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / 2.0**squarings
    term = total = np.eye(a.shape[0])
    for k in range(1, 21):
        term = term @ x / k
        total = total + term
    for _ in range(squarings):
        total = total @ total
    return total


class Controller(NamedTuple):
    """A controller as an init/step pair (closed over the static model and settings)."""

    name: str
    # sign_eps: None, or the smooth sign's width overriding ControlSettings.sign_eps (make_sign)
    init: Callable  # (gains, nominal, t, q, qd, reference, sign_eps=None) -> CascadeState
    step: Callable  # (gains, nominal, state, t, q, qd, reference, sign_eps=None) -> (u, CascadeState, ControlLog)

    def with_sign_eps(self, eps) -> "Controller":
        """This controller with ``eps`` as its smooth sign's width (None: unchanged)."""
        if eps is None:
            return self
        return self._replace(init=functools.partial(self.init, sign_eps=eps), step=functools.partial(self.step, sign_eps=eps))


def make_cascade(
    name: str, model, settings: ControlSettings, law_u: ChannelLaw, law_f: ChannelLaw, attitude_reference: str = "raw"
) -> Controller:
    """Assemble a controller from two channel laws (see module docstring).

    ``attitude_reference`` is the law's choice used when ``settings.attitude_reference`` is "auto".
    """
    static_sign = make_sign(settings)
    filt_a, filt_b = (np.asarray(x).tolist() for x in command_filter_matrices(settings))
    wn, zeta = settings.filter_wn, settings.filter_zeta
    reference = attitude_reference if settings.attitude_reference == "auto" else settings.attitude_reference
    use_raw = reference == "raw"

    def channels(nominal, t, q, qd, reference, attitude, attitude_rate, attitude_acc):
        form = decoupled_form(model, nominal, q, qd)
        ref, ref_dot, ref_ddot = reference.derivatives(t, order=2)
        dtype = q.dtype
        u = Channel(
            q=form.com[:2],
            qd=form.com_velocity[:2],
            q_d=ref[:2],
            qd_d=ref_dot[:2],
            qdd_d=ref_ddot[:2],
            mass=form.total_mass * jnp.eye(2, dtype=dtype),
            bias=jnp.zeros(2, dtype),
            input_matrix=jnp.eye(2, dtype=dtype),
            input_inverse=None,
        )
        f = Channel(
            q=jnp.concatenate([form.com[2:], q[3:]]),
            qd=jnp.concatenate([form.com_velocity[2:], qd[3:]]),
            q_d=jnp.concatenate([ref[2:3], attitude, ref[3:]]),
            qd_d=jnp.concatenate([ref_dot[2:3], attitude_rate, ref_dot[3:]]),
            qdd_d=jnp.concatenate([ref_ddot[2:3], attitude_acc, ref_ddot[3:]]),
            mass=form.M_f,
            bias=form.C_f,
            input_matrix=form.B_f,
            input_inverse=form.B_f_inverse,
        )
        return form, u, f

    def inverse_dynamics(channel: Channel, out: LawOutput):
        force = channel.bias + channel.mass @ out.accel + out.force_extra
        solved = force if channel.input_inverse is None else channel.input_inverse @ force
        return solved + out.input_extra

    def raw_attitude(gains, state, form, u_ch, f_ch, q, sign):
        u_u = inverse_dynamics(u_ch, law_u.output(gains, state.law_u, u_ch, sign))
        thrust_bar = inverse_dynamics(f_ch, law_f.output(gains, state.law_f, f_ch, sign))[0]
        return u_u, thrust_bar, attitude_from_virtual_input(u_u, thrust_bar, q[5])

    def init(gains, nominal, t, q, qd, reference, sign_eps=None):
        sign = static_sign if sign_eps is None else make_sign(settings, sign_eps)
        zeros2 = jnp.zeros(2, q.dtype)
        form, u_ch, f_ch = channels(nominal, t, q, qd, reference, zeros2, zeros2, zeros2)
        provisional = CascadeState(law_u.init(gains, u_ch), law_f.init(gains, f_ch), zeros2, zeros2)
        _, _, attitude0 = raw_attitude(gains, provisional, form, u_ch, f_ch, q, sign)
        # Start the filter at rest on the first command, then take every law's initial
        # errors (RISE keeps e2(0)) with that desired attitude.
        _, u_ch, f_ch = channels(nominal, t, q, qd, reference, attitude0, zeros2, zeros2)
        return CascadeState(law_u.init(gains, u_ch), law_f.init(gains, f_ch), attitude0, zeros2)

    def step(gains, nominal, state, t, q, qd, reference, sign_eps=None):
        sign = static_sign if sign_eps is None else make_sign(settings, sign_eps)
        zeros2 = jnp.zeros(2, q.dtype)
        form, u_ch, f_ch = channels(nominal, t, q, qd, reference, state.attitude, state.attitude_rate, zeros2)
        u_u, thrust_bar, attitude_raw = raw_attitude(gains, state, form, u_ch, f_ch, q, sign)
        attitude_acc = -2.0 * zeta * wn * state.attitude_rate - wn**2 * (state.attitude - attitude_raw)
        f_ch = f_ch._replace(qdd_d=f_ch.qdd_d.at[1:3].set(attitude_acc))
        if use_raw:
            f_ch = f_ch._replace(q_d=f_ch.q_d.at[1:3].set(attitude_raw))
        u_bar = inverse_dynamics(f_ch, law_f.output(gains, state.law_f, f_ch, sign))
        vertical = form.thrust_direction[2]  # b3^T R b3
        u = jnp.concatenate([u_bar[:1] / vertical, u_bar[1:]])

        applied_u = form.B_u * u[0]  # the x-y force the thrust actually produces
        applied_f = f_ch.input_matrix @ u_bar
        # The filter matrices are Python floats (weakly typed), so the state keeps the
        # rollout's dtype.
        x1 = filt_a[0][0] * state.attitude + filt_a[0][1] * state.attitude_rate + filt_b[0] * attitude_raw
        x2 = filt_a[1][0] * state.attitude + filt_a[1][1] * state.attitude_rate + filt_b[1] * attitude_raw
        new_state = CascadeState(
            law_u=law_u.update(gains, state.law_u, u_ch, applied_u, sign, settings.dt),
            law_f=law_f.update(gains, state.law_f, f_ch, applied_f, sign, settings.dt),
            attitude=x1,
            attitude_rate=x2,
        )
        log = ControlLog(f_ch.q_d, attitude_raw, form.com, u_u, thrust_bar)
        return u, new_state, log

    return Controller(name=name, init=init, step=step)


__all__ = [
    "Channel",
    "ChannelLaw",
    "CascadeState",
    "ControlLog",
    "ControlSettings",
    "Controller",
    "LawOutput",
    "attitude_from_virtual_input",
    "command_filter_matrices",
    "make_cascade",
    "make_sign",
]
