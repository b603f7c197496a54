"""Closed-loop simulation: the true plant under a controller, one ``lax.scan`` over the horizon.

Plant: eq. (1) with the TRUE parameters and the disturbance, integrated by fixed-step RK4
(step ``dt``). Controller: evaluated once per control period (``control_every`` plant
steps) with the NOMINAL parameters; zero-order hold in between.

A rollout is a pure function ``run(true_params, nominal_params, gains, scenario)``, so
Monte Carlo vmaps it over parameter draws and the tuner differentiates it w.r.t. gains.
Failure (NaN/Inf, |roll| or |pitch| >= pi/2 -- Assumption 1 --, T <= 0 -- Assumption 2 --,
or a true-CoM error norm above ``SimSettings.max_position_error``) is detected inside the scan: the state freezes at the last good step and the result
carries a status code and the step of failure; nothing raises inside jit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp

from rise_jax.controllers import ControlSettings, make_controller
from rise_jax.gains import GAIN_SPECS
from rise_jax.decoupled import decoupled_form
from rise_jax.dynamics import plant_accelerations
from rise_jax.kinematics import system_com, tool_position

STATUS_NAMES = ("ok", "nan", "attitude-limit", "nonpositive-thrust", "tracking-lost")
OK, NAN, ATTITUDE_LIMIT, NONPOSITIVE_THRUST, TRACKING_LOST = range(5)


@dataclass(frozen=True)
class SimSettings:
    """Static settings of a rollout (hashable; resolved before tracing)."""

    duration: float = 15.0  # s
    dt: float = 1e-3  # s, RK4 step of the plant
    control_every: int = 1  # plant steps per control period
    final_window: float = 5.0  # s, window of the final_rms_* metrics
    record: bool = True  # keep the trajectory (False: metrics only, for large batches)
    control: ControlSettings = field(default_factory=ControlSettings)
    # Realism guards (off by default, so the paper reproduction is unchanged; the tuner
    # turns them on): clip the applied input to the model file's [limits], and add
    # seeded Gaussian noise to the measured q and qd the controller sees.
    saturate: bool = False
    noise_q: float = 0.0  # std of the measurement noise on q (m, rad)
    noise_qd: float = 0.0  # std on qd (m/s, rad/s)
    # Reverse-mode memory: > 0 wraps every chunk of this many control steps in
    # jax.checkpoint, so the gradient stores one carry per chunk, not every step.
    checkpoint_every: int = 0
    # True also wraps every control step in jax.checkpoint: the backward pass recomputes
    # a step's intermediates from its carry instead of storing them. 16 draws x 2 s f32:
    # value_and_grad 1.26 s with 100-step chunks + remat and 0 MiB of XLA temp buffers,
    # 1.09 s / 34 MiB with 500-step chunks alone, 1.37 s / 134 MiB unchunked
    # (experiments/bench.py (d), one run).
    remat_step: bool = False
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
        for name in ("dt", "duration"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number of seconds, got {value}")
        if not self.final_window > 0:
            raise ValueError(f"final_window must be positive, got {self.final_window}")
        if int(self.control_every) != self.control_every or self.control_every < 1:
            raise ValueError(f"control_every must be a positive integer, got {self.control_every}")
        if self.n_steps < 1:
            raise ValueError(
                f"duration {self.duration} s is shorter than one control period "
                f"({self.control_period:g} s = dt x control_every); lengthen the duration or shorten the period"
            )
        if self.n_steps > 100_000_000:
            raise ValueError(f"{self.n_steps} control steps is too many; use a longer dt or a shorter duration")
        if not (0 <= self.noise_q < math.inf and 0 <= self.noise_qd < math.inf):
            raise ValueError("measurement noise levels must be finite and >= 0")
        if not self.max_position_error > 0:
            raise ValueError(f"max_position_error must be positive (inf: no bound), got {self.max_position_error}")
        if int(self.checkpoint_every) != self.checkpoint_every or self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be a non-negative integer, got {self.checkpoint_every}")
        if not self.thrust_margin > 0 or not 0 < self.tilt_margin < math.pi / 2:
            raise ValueError("thrust_margin must be > 0 and tilt_margin in (0, pi/2)")

    @property
    def controller_settings(self) -> ControlSettings:
        """The controller's settings with its period set to this rollout's control period."""
        return _replace(self.control, dt=self.control_period)

    @property
    def control_period(self) -> float:
        return self.dt * self.control_every

    @property
    def n_steps(self) -> int:
        """Number of control periods in the horizon."""
        return int(round(self.duration / self.control_period))


def _replace(settings: ControlSettings, **changes) -> ControlSettings:
    values = {k: getattr(settings, k) for k in settings.__dataclass_fields__}
    values.update(changes)
    return ControlSettings(**values)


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
    # The controller tracks its own CoM estimate p_hat_c (nominal parameters, measured q):
    # p_hat_c - p_d is the error gains can reduce; p_c - p_hat_c is an offset set by the
    # plant's parameters and the arm's pose that no gain removes.
    rms_com_estimate_error: jnp.ndarray  # (3,) m, p_hat_c - p_d
    final_rms_com_estimate_error: jnp.ndarray  # (3,) over the final window
    final_rms_com_offset: jnp.ndarray  # (3,) m, p_c - p_hat_c over the final window
    integrated_squared_com_estimate_error: jnp.ndarray  # (3,) int (p_hat_c - p_d)^2 dt
    # Tool point (the model's [tool]): its true world position against where it would be
    # with the arm, attitude and CoM on their references (the nominal model's kinematics).
    rms_ee_error: jnp.ndarray  # (3,) m
    final_rms_ee_error: jnp.ndarray  # (3,) m over the final window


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


class RolloutResult(NamedTuple):
    metrics: Metrics
    trajectory: Trajectory | None


class _Sums(NamedTuple):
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


def make_rollout(model, controller: str, settings: SimSettings = SimSettings()):
    """Build ``run(true_params, nominal_params, gains, scenario, key=None, sign_eps=None) -> RolloutResult``.

    Not jitted (jit or vmap it at the call site). ``key`` seeds the measurement noise
    (``settings.noise_q`` / ``noise_qd``); it is ignored when both are 0. ``sign_eps``,
    when given, is the smooth sign's width in place of ``settings.control.sign_eps``
    (``control.sign`` must be "smooth"); it may be traced, so a tuner anneals it without
    recompiling.
    """
    base_ctrl = make_controller(controller, model, settings.controller_settings)
    dt, substeps, period = settings.dt, settings.control_every, settings.control_period
    n_steps = settings.n_steps
    final_start = settings.duration - settings.final_window
    n = model.n_joints
    lower, upper = jnp.asarray(model.input_lower), jnp.asarray(model.input_upper)
    noisy = settings.noise_q > 0 or settings.noise_qd > 0
    chunk = settings.checkpoint_every or n_steps
    n_chunks = -(-n_steps // chunk)  # padded steps beyond n_steps are no-ops

    # RK4 as a loop over its stages (and the substeps of one control period): one compiled
    # copy of the dynamics instead of four, and every stage's state crosses a loop
    # boundary (compile time of a closed-loop rollout: ~21 s instead of ~34 s; the run time
    # is unchanged, experiments/profile_step.py).
    stage_offset = jnp.asarray([0.0, 0.5, 0.5, 1.0])  # c_i of RK4
    stage_weight = jnp.asarray([1.0, 2.0, 2.0, 1.0]) / 6.0  # b_i

    def plant_step(true_params, q, qd, u, t, disturbance):
        dtype = q.dtype

        def deriv(x, tau):
            qq, vv = x[: model.n_dof], x[model.n_dof :]
            return jnp.concatenate([vv, plant_accelerations(model, true_params, qq, vv, u, disturbance(tau))])

        def stage(j, carry):
            x, x_next, k_prev = carry
            i = j % 4
            start = jnp.where(i == 0, x_next, x)  # a new substep starts from the last result
            h = stage_offset.astype(dtype)[i] * dt
            tau = t + (j // 4).astype(dtype) * dt + h
            k = deriv(start + h * k_prev, tau)  # h = 0 at i = 0
            x_next = jnp.where(i == 0, start, x_next) + stage_weight.astype(dtype)[i] * dt * k
            return start, x_next, k

        x0 = jnp.concatenate([q, qd])
        _, x, _ = jax.lax.fori_loop(0, 4 * substeps, stage, (x0, x0, jnp.zeros_like(x0)))
        return x[: model.n_dof], x[model.n_dof :]

    def run(true_params, nominal_params, gains, scenario, key=None, sign_eps=None):
        check_inputs(model, controller, gains, scenario)
        ctrl = base_ctrl.with_sign_eps(sign_eps)
        dtype = true_params.base_mass.dtype
        if noisy and key is None:
            raise ValueError("measurement noise is on: pass a jax.random key to the rollout")
        q0, qd0 = initial_state(model, true_params, scenario)
        cstate0 = ctrl.init(gains, nominal_params, jnp.zeros((), dtype), q0, qd0, scenario.reference)
        hover = jnp.zeros(model.n_inputs, dtype).at[0].set(nominal_params.total_mass * model.gravity)
        thrust_margin = settings.thrust_margin * hover[0]
        n_err = 9 + n
        sums0 = _Sums(
            effort=jnp.zeros(model.n_inputs, dtype),
            peak_input=jnp.zeros(model.n_inputs, dtype),
            saturated=jnp.zeros(model.n_inputs, dtype),
            squares=jnp.zeros(n_err, dtype),
            final_squares=jnp.zeros(n_err, dtype),
            count=jnp.zeros((), dtype),
            final_count=jnp.zeros((), dtype),
            max_abs_position=jnp.zeros(3, dtype),
            min_thrust=jnp.full((), jnp.inf, dtype),
            max_thrust=jnp.full((), -jnp.inf, dtype),
            safety=jnp.zeros(3, dtype),
            estimate_squares=jnp.zeros(9, dtype),
            final_estimate_squares=jnp.zeros(9, dtype),
        )
        bound = settings.max_position_error
        carry0 = (q0, qd0, cstate0, jnp.int32(OK), jnp.int32(-1), sums0)

        def measure(q, qd, k):
            if not noisy:
                return q, qd
            kq, kqd = jax.random.split(jax.random.fold_in(key, k))
            return (
                q + settings.noise_q * jax.random.normal(kq, q.shape, dtype),
                qd + settings.noise_qd * jax.random.normal(kqd, qd.shape, dtype),
            )

        def body(carry, k):
            q, qd, cstate, status, fail_step, sums = carry
            t = k.astype(dtype) * period
            q_meas, qd_meas = measure(q, qd, k)
            u, cstate_next, log = ctrl.step(gains, nominal_params, cstate, t, q_meas, qd_meas, scenario.reference)
            u_applied = jnp.clip(u, lower, upper) if settings.saturate else u
            q_next, qd_next = plant_step(true_params, q, qd, u_applied, t, scenario.disturbance)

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
            new_status = _failure_code(q_next, qd_next, u)
            if math.isfinite(bound):
                lost = jnp.sum(err[:3] ** 2) > bound**2
                new_status = jnp.where((new_status == OK) & lost, TRACKING_LOST, new_status).astype(jnp.int32)
            failing = ok & (new_status != OK)
            live = ok & ~failing
            weight = live.astype(dtype)
            in_final = weight * (t >= final_start - 0.5 * period).astype(dtype)
            outside = ((u < lower) | (u > upper)).astype(dtype)
            # The failing step counts too: its state q is still good and its command (or the
            # state it leads to) is what the margins warn about. where(), not a product,
            # so a NaN of a dead step cannot leak into the sum.
            excursion = _margin_excursion(u[0], q[3:5], thrust_margin, settings.tilt_margin)
            safety = jnp.where(ok & jnp.all(jnp.isfinite(excursion)), sums.safety + excursion**2, sums.safety)
            commanded = ok & jnp.isfinite(u[0])
            final = in_final > 0
            # where(), not a product with the 0/1 weights: a NaN of a dead step must not leak.
            add = lambda total, x, on=live: jnp.where(on, total + x, total)  # noqa: E731
            sums = _Sums(
                effort=add(sums.effort, (u - hover) ** 2),
                peak_input=jnp.where(live, jnp.maximum(sums.peak_input, jnp.abs(u)), sums.peak_input),
                saturated=add(sums.saturated, outside),
                squares=add(sums.squares, err**2),
                final_squares=add(sums.final_squares, err**2, final),
                count=sums.count + weight,
                final_count=sums.final_count + in_final,
                max_abs_position=jnp.where(
                    live, jnp.maximum(sums.max_abs_position, jnp.abs(err[:3])), sums.max_abs_position
                ),
                # The failing step's command counts: a non-positive thrust is the failure.
                min_thrust=jnp.where(commanded, jnp.minimum(sums.min_thrust, u[0]), sums.min_thrust),
                max_thrust=jnp.where(commanded, jnp.maximum(sums.max_thrust, u[0]), sums.max_thrust),
                safety=safety,
                estimate_squares=add(sums.estimate_squares, err_hat**2),
                final_estimate_squares=add(sums.final_estimate_squares, err_hat**2, final),
            )
            keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(live, a, b), new, old)  # noqa: E731
            q_out, qd_out = keep(q_next, q), keep(qd_next, qd)
            cstate_out = keep(cstate_next, cstate)
            status = jnp.where(failing, new_status, status)
            fail_step = jnp.where(failing, k, fail_step)
            record = None
            if settings.record:
                record = Trajectory(t, q, qd, u, com, com_d, log.q_f_desired, log.com_estimate, tool, tool_d)
            return (q_out, qd_out, cstate_out, status, fail_step, sums), record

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
        (_, _, _, status, fail_step, sums) = final_carry
        return RolloutResult(_metrics(sums, status, fail_step, n, period, n_steps), trajectory)

    return run


def _margin_excursion(thrust, roll_pitch, thrust_margin, tilt_margin):
    """(3,) excursions past the safety margins, 0 inside them and 1 at the failure boundary."""
    low_thrust = jax.nn.relu(thrust_margin - thrust) / thrust_margin
    tilt = jax.nn.relu(jnp.abs(roll_pitch) - tilt_margin) / (jnp.pi / 2 - tilt_margin)
    return jnp.concatenate([low_thrust[None], tilt])


def check_inputs(model, controller: str, gains: dict, scenario) -> None:
    """Gains and scenario against the model's channels, in the model's terms, before any
    array arithmetic could fail with a bare shape error (shapes are static under jit/vmap)."""
    n = model.n_joints
    sizes = {"u": 2, "f": 4 + n, "scalar": None}
    for name, group in GAIN_SPECS[controller].items():
        if name not in gains:
            raise ValueError(f"{controller} gains miss {name!r}; build them with default_gains({controller!r}, model, params)")
        shape = jnp.shape(gains[name])
        want = () if sizes[group] is None else (sizes[group],)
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


def _failure_code(q, qd, u):
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(qd)) & jnp.all(jnp.isfinite(u))
    tilted = (jnp.abs(q[3]) >= jnp.pi / 2) | (jnp.abs(q[4]) >= jnp.pi / 2)
    return jnp.where(
        ~finite, NAN, jnp.where(u[0] <= 0, NONPOSITIVE_THRUST, jnp.where(tilted, ATTITUDE_LIMIT, OK))
    ).astype(jnp.int32)


def _metrics(sums: _Sums, status, fail_step, n, period, n_steps) -> Metrics:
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
    )


def status_name(code) -> str:
    return STATUS_NAMES[int(code)]
