"""Closed-loop simulation: the true plant under a controller, one ``lax.scan`` over the horizon.

One control period composes the loop's parts (:mod:`rise_jax.loop`): the observer
(sensor and estimator) gives the controller its view of the true state; the controller
(NOMINAL parameters) computes u; the actuator turns u into the plant's input (rotor
allocation and motor lag, or the ideal [T; tau]); the plant (eq. (1) with the TRUE
parameters and the disturbance, fixed-step RK4 of ``dt``) advances ``control_every``
steps with the command held (zero-order hold). Which parts: ``SimSettings.realism``.

A rollout is a pure function ``run(true_params, nominal_params, gains, scenario)``, so
Monte Carlo vmaps it over parameter draws and the tuner differentiates it w.r.t. gains.
Failure (NaN/Inf, |roll| or |pitch| >= pi/2 -- Assumption 1 --, T <= 0 -- Assumption 2 --,
or a true-CoM error norm above ``SimSettings.max_position_error``) is detected inside the scan: the state freezes at the last good step and the result
carries a status code and the step of failure; nothing raises inside jit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp

from rise_jax.controllers import ControlSettings, gain_spec, make_controller
from rise_jax.loop.accumulate import Judge, Metrics, StepSignals, accumulate, finish, initial_sums
from rise_jax.loop.observer import make_observer
from rise_jax.loop.plant import make_plant_step
from rise_jax.loop.realism import IDEAL, Realism
from rise_jax.physics.decoupled import decoupled_form
from rise_jax.physics.kinematics import system_com, tool_position

STATUS_NAMES = ("ok", "nan", "attitude-limit", "nonpositive-thrust", "tracking-lost")
OK, NAN, ATTITUDE_LIMIT, NONPOSITIVE_THRUST, TRACKING_LOST = range(5)


@dataclass(frozen=True)
class Numerics:
    """How the horizon is discretised: its length, the plant's RK4 step, the control period."""

    duration: float = 15.0  # s
    dt: float = 1e-3  # s, RK4 step of the plant
    control_every: int = 1  # plant steps per control period

    def __post_init__(self):
        for name in ("dt", "duration"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number of seconds, got {value}")
        if int(self.control_every) != self.control_every or self.control_every < 1:
            raise ValueError(f"control_every must be a positive integer, got {self.control_every}")
        if self.n_steps < 1:
            raise ValueError(
                f"duration {self.duration} s is shorter than one control period "
                f"({self.control_period:g} s = dt x control_every); lengthen the duration or shorten the period"
            )
        if self.n_steps > 100_000_000:
            raise ValueError(f"{self.n_steps} control steps is too many; use a longer dt or a shorter duration")

    @property
    def control_period(self) -> float:
        return self.dt * self.control_every

    @property
    def n_steps(self) -> int:
        """Number of control periods in the horizon."""
        return int(round(self.duration / self.control_period))


@dataclass(frozen=True)
class Vehicle:
    """What the vehicle is: its sensors, estimator and actuators, input limits and measurement noise."""

    # The realism profile (rise_jax.loop.realism); the default, the ideal profile, is
    # perfect sensing and the ideal [T; tau] actuator.
    realism: Realism = IDEAL
    # Realism guards of the ideal actuator (off by default, so the paper reproduction is
    # unchanged; the tuner turns them on): clip the applied input to the model file's
    # [limits], and add seeded Gaussian noise to the measured q and qd the controller sees.
    saturate: bool = False
    noise_q: float = 0.0  # std of the measurement noise on q (m, rad)
    noise_qd: float = 0.0  # std on qd (m/s, rad/s)

    def __post_init__(self):
        if not (0 <= self.noise_q < math.inf and 0 <= self.noise_qd < math.inf):
            raise ValueError("measurement noise levels must be finite and >= 0")


@dataclass(frozen=True)
class Memory:
    """How a rollout is computed, never what it computes: what it keeps, and what reverse mode stores."""

    record: bool = True  # keep the trajectory (False: metrics only, for large batches)
    # Reverse-mode memory: > 0 wraps every chunk of this many control steps in
    # jax.checkpoint, so the gradient stores one carry per chunk, not every step.
    checkpoint_every: int = 0
    # True also wraps every control step in jax.checkpoint: the backward pass recomputes
    # a step's intermediates from its carry instead of storing them. 16 draws x 2 s f32:
    # value_and_grad 1.26 s with 100-step chunks + remat and 0 MiB of XLA temp buffers,
    # 1.09 s / 34 MiB with 500-step chunks alone, 1.37 s / 134 MiB unchunked
    # (experiments/bench.py (d), one run).
    remat_step: bool = False

    def __post_init__(self):
        if int(self.checkpoint_every) != self.checkpoint_every or self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be a non-negative integer, got {self.checkpoint_every}")


@dataclass(frozen=True)
class Judging:
    """How an outcome is scored: the final-metrics window, the safety margins, the tracking bound."""

    final_window: float = 5.0  # s, window of the final_rms_* metrics
    # Safety margins of the ``safety_violation`` metric (a smooth, differentiable warning
    # that grows BEFORE a failure, so a tuner gets a gradient away from it; the failure
    # tests themselves are unchanged): thrust below ``thrust_margin`` x the nominal hover
    # thrust m_hat_L g (Assumption 2 needs T > 0), and |roll| or |pitch| above
    # ``tilt_margin`` rad (Assumption 1 needs < pi/2). The defaults sit outside every
    # successful draw we have seen (T >= ~0.6 x hover, tilt <= ~0.36 rad on scenario 2,
    # +-30 % per-body draws, saturation on) and inside the ~0.1 s run-up of every failure.
    thrust_margin: float = 0.25
    tilt_margin: float = 0.4
    # m: a rollout whose true-CoM error norm exceeds this has lost the reference (status
    # "tracking-lost"); inf switches the check off.
    max_position_error: float = 2.0

    def __post_init__(self):
        if not self.final_window > 0:
            raise ValueError(f"final_window must be positive, got {self.final_window}")
        if not self.max_position_error > 0:
            raise ValueError(f"max_position_error must be positive (inf: no bound), got {self.max_position_error}")
        if not self.thrust_margin > 0 or not 0 < self.tilt_margin < math.pi / 2:
            raise ValueError("thrust_margin must be > 0 and tilt_margin in (0, pi/2)")


# The groups of SimSettings besides ``control``: attribute name -> class. Every field of a
# group is also a keyword of SimSettings and an attribute of it ("flat names").
GROUPS = {"numerics": Numerics, "vehicle": Vehicle, "memory": Memory, "judging": Judging}
_GROUP_OF = {f.name: group for group, cls in GROUPS.items() for f in fields(cls)}


@dataclass(frozen=True, init=False)
class SimSettings:
    """Static settings of a rollout (hashable; resolved before tracing), in four groups and
    the controller's settings:

    ``numerics`` (:class:`Numerics`)  duration, dt, control_every (so control_period, n_steps)
    ``vehicle`` (:class:`Vehicle`)    realism, saturate, noise_q, noise_qd
    ``memory`` (:class:`Memory`)      record, checkpoint_every, remat_step
    ``judging`` (:class:`Judging`)    final_window, thrust_margin, tilt_margin, max_position_error
    ``control`` (:class:`ControlSettings`)

    Build it from groups, from the fields' own names, or both (a name given alone changes
    that field of its group, the one passed or the default)::

        SimSettings(duration=5.0, saturate=True, record=False)
        SimSettings(numerics=Numerics(duration=5.0), vehicle=Vehicle(saturate=True), memory=Memory(record=False))

    Every field reads under its own name too (``settings.duration``, ``settings.n_steps``).
    :meth:`replace` changes fields or groups; :meth:`as_dict` gives the flat names.
    """

    numerics: Numerics
    vehicle: Vehicle
    memory: Memory
    judging: Judging
    control: ControlSettings

    def __init__(self, *, numerics: Numerics | None = None, vehicle: Vehicle | None = None,
                 memory: Memory | None = None, judging: Judging | None = None,
                 control: ControlSettings | None = None, **fields_by_name):  # fmt: skip
        groups = {"numerics": numerics, "vehicle": vehicle, "memory": memory, "judging": judging}
        changes = {name: {} for name in GROUPS}
        for name, value in fields_by_name.items():
            if name not in _GROUP_OF:
                raise TypeError(f"SimSettings got an unexpected keyword argument {name!r}")
            changes[_GROUP_OF[name]][name] = value
        for name, cls in GROUPS.items():
            group = groups[name] if groups[name] is not None else cls()
            if not isinstance(group, cls):
                raise TypeError(f"SimSettings {name} must be a {cls.__name__}, got {type(group).__name__}")
            object.__setattr__(self, name, replace(group, **changes[name]) if changes[name] else group)
        object.__setattr__(self, "control", control if control is not None else ControlSettings())

    def replace(self, **changes) -> SimSettings:
        """These settings with ``changes``: groups (``numerics=Numerics(...)``, ``control=...``)
        and fields under their own names (``duration=5.0``), each checked by its group."""
        return SimSettings(**{**self.groups(), **changes})

    def groups(self) -> dict:
        """{"numerics": ..., "vehicle": ..., "memory": ..., "judging": ..., "control": ...}"""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def as_dict(self, without: tuple[str, ...] = ()) -> dict:
        """Every field under its own name and ``control`` as a dict of its own (the layout of
        ``dataclasses.asdict`` on one flat dataclass; a tuning run's fingerprint is made of
        it), leaving out the groups named in ``without`` ("memory", ...)."""
        out = {}
        for name, group in self.groups().items():
            if name in without:
                continue
            values = asdict(group)
            out.update({"control": values} if name == "control" else values)
        return out

    @property
    def controller_settings(self) -> ControlSettings:
        """The controller's settings with its period set to this rollout's control period."""
        return _replace(self.control, dt=self.control_period)

    @property
    def control_period(self) -> float:
        """s, dt x control_every."""
        return self.numerics.control_period

    @property
    def n_steps(self) -> int:
        """Number of control periods in the horizon."""
        return self.numerics.n_steps


def _flat_name(group: str, name: str) -> property:
    return property(lambda self: getattr(getattr(self, group), name), doc=f"``{group}.{name}``")


for _name, _group in _GROUP_OF.items():
    setattr(SimSettings, _name, _flat_name(_group, _name))


def _replace(settings: ControlSettings, **changes) -> ControlSettings:
    values = {k: getattr(settings, k) for k in settings.__dataclass_fields__}
    values.update(changes)
    return ControlSettings(**values)


class Trajectory(NamedTuple):
    """Recorded signals, one row per control step (S steps)."""

    t: jnp.ndarray  # (S,) s
    q: jnp.ndarray  # (S, 6 + n)
    qd: jnp.ndarray  # (S, 6 + n)
    u: jnp.ndarray  # (S, 4 + n) commanded input [T; tau_phi; tau_theta]; the plant gets clip(u, [limits]) when saturating
    com: jnp.ndarray  # (S, 3) true CoM of the whole system
    com_desired: jnp.ndarray  # (S, 3) p_d
    q_f_desired: jnp.ndarray  # (S, 4 + n) [z_d; roll_d; pitch_d; yaw_d; theta_d]
    com_estimate: jnp.ndarray  # (S, 3) the controller's CoM estimate (nominal model)
    tool: jnp.ndarray  # (S, 3) true world position of the tool point
    tool_desired: jnp.ndarray  # (S, 3) the tool point on the reference (see Metrics.rms_ee_error)
    q_estimate: jnp.ndarray  # (S, 6 + n) the state the controller was given (the observer's output)
    qd_estimate: jnp.ndarray  # (S, 6 + n)
    rotor_thrust: jnp.ndarray  # (S, r) N, actual rotor thrusts at the start of each period (r = 0: ideal actuator)
    rotor_setpoint: jnp.ndarray  # (S, r) N, the allocated thrust setpoints


class RolloutResult(NamedTuple):
    metrics: Metrics
    trajectory: Trajectory | None


def initial_state(model, params, scenario, t0=0.0):
    """The true system at rest on the reference: CoM at p_d(0), level, arm at theta_d(0).

    Velocities from the reference: p_c' = p_d'(0), theta' = theta_d'(0), yaw' = yaw_d'(0),
    roll' = pitch' = 0 (the base velocity follows from p' = p_c' + S r').
    """
    ref, ref_dot = scenario.reference.derivatives(jnp.asarray(t0, params.base_mass.dtype), order=1)
    dtype = ref.dtype
    zero = jnp.zeros((), dtype)
    r = jnp.concatenate([jnp.stack([zero, zero, ref[3]]), ref[4:]])
    r_dot = jnp.concatenate([jnp.stack([zero, zero, ref_dot[3]]), ref_dot[4:]])
    q_origin = jnp.concatenate([jnp.zeros(3, dtype), r])
    offset = system_com(model, params, q_origin)  # p_c - p
    q = jnp.concatenate([ref[:3] - offset, r])
    S = decoupled_form(model, params, q, jnp.zeros_like(q)).S
    qd = jnp.concatenate([ref_dot[:3] + S @ r_dot, r_dot])
    return q, qd


class LoopState(NamedTuple):
    """What one control period carries forward: the true plant and every part's own state."""

    q: jnp.ndarray  # (6 + n,) true generalised coordinates
    qd: jnp.ndarray  # (6 + n,)
    controller: object  # the controller's state (RISE: e2(0), its integral, the command filter)
    observer: object  # sensor holds and latency buffers, the estimator's filters
    actuator: object  # rotor thrusts and joint torques (the lagged ones)


class PeriodLog(NamedTuple):
    """What one control period computed on the way (for the metrics and the trajectory)."""

    t: jnp.ndarray  # () s
    q_seen: jnp.ndarray  # (6 + n,) the observer's output, what the controller was given
    qd_seen: jnp.ndarray
    u: jnp.ndarray  # (4 + n,) the commanded input
    setpoint: object  # the actuator's setpoints (rise_jax.loop.actuators.Setpoint)
    control: object  # the controller's log (q_f_desired, com_estimate, ...)


class ClosedLoop(NamedTuple):
    """One rollout's loop: its initial state and the map of one control period."""

    state: LoopState  # at t = 0
    period: object  # period(state, k) -> (next state, PeriodLog)
    hover: jnp.ndarray  # (4 + n,) the nominal hover input [m_hat_L g; 0]


def make_closed_loop(model, controller: str, settings: SimSettings = SimSettings(), forward_mode: bool = False):
    """Build ``start(true_params, nominal_params, gains, scenario, key=None, sign_eps=None, realism_params=None) -> ClosedLoop``.

    One control period composes the loop's parts, each a pure function over its own state:

        true state -> observer (sensor, estimator) -> controller -> actuator -> plant (RK4)

    The parts come from ``settings.realism`` (:mod:`rise_jax.loop.realism`). The rollout
    scans ``period`` over the horizon; the sampled-loop analysis
    (:mod:`rise_jax.analysis.sampled_loop`) differentiates it with respect to the state.
    Arguments as :func:`make_rollout`'s ``run``. ``forward_mode``: a plant that forward-mode
    autodiff can differentiate (:func:`rise_jax.loop.plant.make_plant_step`).
    """
    base_ctrl = make_controller(controller, model, settings.controller_settings)
    period_s = settings.control_period
    realism = settings.realism
    observer = make_observer(model, realism, period_s, settings.noise_q, settings.noise_qd)
    actuator = realism.actuator(model, clip=settings.saturate)
    plant_step = make_plant_step(model, settings.dt, settings.control_every, forward_mode)

    def start(true_params, nominal_params, gains, scenario, key=None, sign_eps=None, realism_params=None):
        check_inputs(model, controller, gains, scenario)
        ctrl = base_ctrl.with_sign_eps(sign_eps)
        dtype = true_params.base_mass.dtype
        if observer.needs_key and key is None:
            raise ValueError("measurement noise is on: pass a jax.random key to the rollout")
        rparams = realism_params if realism_params is not None else realism.default_params(model, dtype)
        q0, qd0 = initial_state(model, true_params, scenario)
        cstate0 = ctrl.init(gains, nominal_params, jnp.zeros((), dtype), q0, qd0, scenario.reference)
        hover = jnp.zeros(model.n_inputs, dtype).at[0].set(nominal_params.total_mass * model.gravity)
        # The vehicle starts in steady flight: its actuators at the hover command's setpoints.
        astate0 = actuator.init(rparams.actuator, actuator.setpoint(rparams.actuator, hover))
        ostate0 = observer.init(rparams, nominal_params, q0, qd0)

        def period(state: LoopState, k):
            q, qd = state.q, state.qd
            t = k.astype(dtype) * period_s
            q_seen, qd_seen, ostate_next = observer.step(rparams, nominal_params, state.observer, q, qd, k, key)
            u, cstate_next, log = ctrl.step(gains, nominal_params, state.controller, t, q_seen, qd_seen,
                                            scenario.reference)  # fmt: skip
            setpoint = actuator.setpoint(rparams.actuator, u)
            if actuator.ideal:
                u_applied = jnp.concatenate([setpoint.delivered, setpoint.joint_torque])
                stage_input = lambda s, qq, vv: (u_applied, None)  # noqa: E731
            else:
                stage_input = lambda s, qq, vv: actuator.plant_input(rparams.actuator, state.actuator, setpoint, s, qq, vv)  # noqa: E731
            q_next, qd_next = plant_step(true_params, q, qd, stage_input, t, scenario.disturbance)
            astate_next = actuator.advance(rparams.actuator, state.actuator, setpoint, period_s)
            return LoopState(q_next, qd_next, cstate_next, ostate_next, astate_next), PeriodLog(
                t, q_seen, qd_seen, u, setpoint, log)

        return ClosedLoop(LoopState(q0, qd0, cstate0, ostate0, astate0), period, hover)

    return start


def make_rollout(model, controller: str, settings: SimSettings = SimSettings()):
    """Build ``run(true_params, nominal_params, gains, scenario, key=None, sign_eps=None, realism=None) -> RolloutResult``.

    Not jitted (jit or vmap it at the call site). Each control period is
    :func:`make_closed_loop`'s map, with the metrics accumulated beside it
    (:mod:`rise_jax.loop.accumulate`) and failures detected after it. The parts come from
    ``settings.realism`` (:mod:`rise_jax.loop.realism`); the ideal profile is perfect
    sensing and the ideal [T; tau] actuator (clipped to the model's [limits] when
    ``settings.saturate``).

    ``key`` seeds the measurement noise (required when the observer draws noise).
    ``sign_eps``, when given, is the smooth sign's width in place of
    ``settings.control.sign_eps`` (``control.sign`` must be "smooth"); it may be traced, so
    a tuner anneals it without recompiling. ``realism`` is the profile's numbers for this
    rollout (:class:`rise_jax.loop.realism.RealismParams`, e.g. one draw of
    :func:`rise_jax.loop.realism.sample_realism`); None: the profile's nominal numbers.
    """
    start = make_closed_loop(model, controller, settings)
    period = settings.control_period
    n_steps = settings.n_steps
    final_start = settings.duration - settings.final_window
    n = model.n_joints
    chunk = settings.checkpoint_every or n_steps
    n_chunks = -(-n_steps // chunk)  # padded steps beyond n_steps are no-ops
    actuator = settings.realism.actuator(model, clip=settings.saturate)  # its rotors, for the metrics
    rotors = actuator.rotors

    def run(true_params, nominal_params, gains, scenario, key=None, sign_eps=None, realism_params=None):
        loop = start(true_params, nominal_params, gains, scenario, key, sign_eps, realism_params)
        dtype = true_params.base_mass.dtype
        hover = loop.hover
        judge = Judge(
            lower=jnp.asarray(model.input_lower), upper=jnp.asarray(model.input_upper), hover=hover,
            thrust_margin=settings.thrust_margin * hover[0], tilt_margin=settings.tilt_margin,
            rotor_min=jnp.asarray(rotors.thrust_min if rotors else [], dtype),
            rotor_max=jnp.asarray(rotors.thrust_max if rotors else [], dtype),
        )  # fmt: skip
        bound = settings.max_position_error
        carry0 = (loop.state, jnp.int32(OK), jnp.int32(-1), initial_sums(n, actuator.n_rotors, dtype))

        def body(carry, k):
            state, status, fail_step, sums = carry
            q = state.q
            next_state, out = loop.period(state, k)
            t, u, setpoint, log = out.t, out.u, out.setpoint, out.control
            q_next, qd_next = next_state.q, next_state.qd

            # Errors at this step (state before integration, the input computed from it).
            com = system_com(model, true_params, q)
            com_d = scenario.reference(t)[:3]
            err = jnp.concatenate(
                [com - com_d, q[:3] - com_d, q[3:6] - log.q_f_desired[1:4], q[6:] - log.q_f_desired[4:]]
            )
            com_hat = log.com_estimate
            tool, tool_d = _tool_points(model, true_params, nominal_params, q, com_d, log.q_f_desired)
            err_hat = jnp.concatenate([com_hat - com_d, com - com_hat, tool - tool_d])

            ok = (status == OK) & (k < n_steps)
            new_status = failure_code(q_next, qd_next, u)
            if math.isfinite(bound):
                lost = jnp.sum(err[:3] ** 2) > bound**2
                new_status = jnp.where((new_status == OK) & lost, TRACKING_LOST, new_status).astype(jnp.int32)
            failing = ok & (new_status != OK)
            live = ok & ~failing
            final = live & (t >= final_start - 0.5 * period)
            undelivered = u[:4] - setpoint.delivered if rotors else jnp.zeros(4, dtype)
            signals = StepSignals(u, err, err_hat, q[3:5], setpoint.rotor_thrust, undelivered)
            sums = accumulate(sums, signals, judge, ok, live, final)
            state_out = jax.tree.map(lambda a, b: jnp.where(live, a, b), next_state, state)
            status = jnp.where(failing, new_status, status)
            fail_step = jnp.where(failing, k, fail_step)
            record = None
            if settings.record:
                record = Trajectory(t, q, state.qd, u, com, com_d, log.q_f_desired, log.com_estimate, tool, tool_d,
                                    out.q_seen, out.qd_seen, state.actuator.rotor_thrust, setpoint.rotor_thrust)  # fmt: skip
            return (state_out, status, fail_step, sums), record

        if settings.remat_step:
            body = jax.checkpoint(body)
        steps = jnp.arange(n_chunks * chunk, dtype=jnp.int32).reshape(n_chunks, chunk)
        if n_chunks == 1:
            final_carry, trajectory = jax.lax.scan(body, carry0, steps[0])
        else:

            @jax.checkpoint
            def chunk_body(carry, ks):
                return jax.lax.scan(body, carry, ks)

            final_carry, trajectory = jax.lax.scan(chunk_body, carry0, steps)
            if trajectory is not None:
                trajectory = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:n_steps], trajectory)
        status, fail_step, sums = final_carry[-3:]
        return RolloutResult(finish(sums, status, fail_step, n, period, n_steps), trajectory)

    return run


def check_inputs(model, controller: str, gains: dict, scenario) -> None:
    """Gains and scenario against the model's channels, in the model's terms, before any
    array arithmetic could fail with a bare shape error (shapes are static under jit/vmap)."""
    n = model.n_joints
    spec = gain_spec(controller)
    for name in spec.names:
        if name not in gains:
            raise ValueError(f"{controller} gains miss {name!r}; build them with default_gains({controller!r}, model, params)")
        shape = jnp.shape(gains[name])
        want = spec.shape(name, n)
        if shape != want:
            raise ValueError(
                f"{controller} gain {name} has shape {shape}, but this {n}-joint arm needs {want}; build gains for "
                f"the model with default_gains({controller!r}, model, params) or `rise-jax gains --model FILE`"
            )
    reference = scenario.reference.sinusoids if hasattr(scenario.reference, "sinusoids") else scenario.reference
    for part, channels, names in ((reference, 4 + n, "reference (x, y, z, yaw, joints)"),
                                  (scenario.disturbance, 6 + n, "disturbance (x, y, z, roll, pitch, yaw, joints)")):  # fmt: skip
        count = jnp.shape(part.offset)[-1]
        if count != channels:
            raise ValueError(
                f"scenario {names.split(' ')[0]} has {count} channels, but this {n}-joint arm needs {channels} "
                f"{names}; build it for the model, e.g. paper_scenario(2, model.n_joints)"
            )


def _tool_points(model, true_params, nominal_params, q, com_d, q_f_desired):
    """(true tool position, tool position on the reference): the reference pose has the
    desired attitude and joints, and its base placed so the nominal CoM sits at p_d."""
    zero = jnp.zeros(3, q.dtype)
    pose = jnp.concatenate([zero, q_f_desired[1:4], q_f_desired[4:]])
    base = com_d - system_com(model, nominal_params, pose)
    desired = tool_position(model, nominal_params, pose.at[:3].set(base))
    return tool_position(model, true_params, q), desired


def failure_code(q, qd, u):
    """The status a period ends with: NAN, NONPOSITIVE_THRUST (T <= 0), ATTITUDE_LIMIT (|roll| or |pitch| >= pi/2) or OK."""
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(qd)) & jnp.all(jnp.isfinite(u))
    tilted = (jnp.abs(q[3]) >= jnp.pi / 2) | (jnp.abs(q[4]) >= jnp.pi / 2)
    return jnp.where(
        ~finite, NAN, jnp.where(u[0] <= 0, NONPOSITIVE_THRUST, jnp.where(tilted, ATTITUDE_LIMIT, OK))
    ).astype(jnp.int32)


def status_name(code) -> str:
    return STATUS_NAMES[int(code)]
