"""experiments.slow_gains: the slowed gains are the original loop in slowed time.

For DOB and ASMC the rule is checked on the control law itself: with every channel slowed
by s, the law fed the time-scaled signals (rates x s, accelerations and forces x s^2) and
stepped by dt / s gives the time-scaled outputs and states. A wrong power of s on any
gain breaks it."""

import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from experiments.slow_gains import slowed
from rise_jax.controllers.asmc import AsmcState, _asmc_law
from rise_jax.controllers.cascade import Channel
from rise_jax.controllers.dob import DobState, _dob_law

S = 0.4  # every channel's loop 0.4 times as fast


def _channel(rng, k):
    def vec():
        return jnp.asarray(rng.normal(size=k))

    mass = rng.normal(size=(k, k))
    return Channel(q=vec(), qd=vec(), q_d=vec(), qd_d=vec(), qdd_d=vec(), mass=jnp.asarray(mass @ mass.T + k * np.eye(k)),
                   bias=vec(), input_matrix=jnp.eye(k), input_inverse=None)  # fmt: skip


def _slowed_channel(ch, s):
    return ch._replace(qd=ch.qd * s, qd_d=ch.qd_d * s, qdd_d=ch.qdd_d * s**2, bias=ch.bias * s**2)


LAWS = {
    # (law, a state, the state in slowed time)
    "dob": (_dob_law, lambda v: DobState(v(), v(), v(), v()),
            lambda st, s: DobState(st.q_filtered, st.q_filtered_rate * s, st.w_filtered * s**2, st.w_filtered_rate * s**3)),
    "asmc": (_asmc_law, lambda v: AsmcState(v()), lambda st, s: AsmcState(st.disturbance_estimate * s**2)),
}  # fmt: skip


@pytest.mark.parametrize("controller", sorted(LAWS))
@pytest.mark.parametrize("sub", ["u", "f"])
def test_slowed_law_is_the_law_in_slowed_time(paper, controller, sub):
    model, nominal = paper
    gains = {k: jnp.asarray(v) for k, v in rise_jax.default_gains(controller, model, nominal).items()}
    slow = {k: jnp.asarray(v) for k, v in slowed(gains, S, S, S, S, 1.0, controller).items()}
    make, new_state, slowed_state = LAWS[controller]
    law = make(sub)
    rng = np.random.default_rng(3)
    k = 2 if sub == "u" else 4 + model.n_joints
    ch = _channel(rng, k)
    state = new_state(lambda: jnp.asarray(rng.normal(size=k)))
    applied, dt = jnp.asarray(rng.normal(size=k)), 1e-3
    ch_s, state_s = _slowed_channel(ch, S), slowed_state(state, S)

    out, out_s = law.output(gains, state, ch, jnp.sign), law.output(slow, state_s, ch_s, jnp.sign)
    np.testing.assert_allclose(out_s.accel, S**2 * out.accel, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out_s.force_extra, S**2 * out.force_extra, rtol=1e-12, atol=1e-12)
    after = law.update(gains, state, ch, applied, jnp.sign, dt)
    after_s = law.update(slow, state_s, ch_s, S**2 * applied, jnp.sign, dt / S)
    for got, want in zip(after_s, slowed_state(after, S)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_unit_factors_leave_every_controller_alone(paper):
    model, nominal = paper
    for controller in ("rise", "dob", "asmc"):
        gains = rise_jax.default_gains(controller, model, nominal)
        same = slowed(gains, controller=controller)
        for name, value in gains.items():
            np.testing.assert_allclose(same[name], value, rtol=1e-15, err_msg=f"{controller} {name}")
