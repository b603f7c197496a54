"""Control allocation (PX4's sequential desaturation, airmode off): exactness, priority, bounds, gradients."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.loop.allocation import allocate, allocates_exactly, body_wrench, delivered
from rise_jax.robot.rotors import HOVER_THRUST, ROTOR_PRESETS, rotor_preset

PRESETS = [rotor_preset(name) for name in ROTOR_PRESETS]
IDS = list(ROTOR_PRESETS)


@functools.cache
def _batched(rotors):
    """allocate over a batch of commands, compiled once per rotor set (the tests share it)."""
    return jax.jit(jax.vmap(lambda c: allocate(rotors, c)))


def _allocate(rotors, command):
    """(thrusts, delivered command) of one command, as NumPy."""
    thrusts = np.asarray(_batched(rotors)(jnp.asarray(command, jnp.float64)[None]))[0]
    return thrusts, rotors.control_matrix() @ thrusts


def _inside(rotors, thrusts, tol=1e-12):
    return np.all(thrusts >= rotors.thrust_min - tol) and np.all(thrusts <= rotors.thrust_max + tol)


def _largest_roll(rotors, thrust):
    """The largest roll torque along B's roll column from B [T; 0; 0; 0] within the bounds."""
    base = rotors.allocation_matrix[:, 0] * thrust
    column = rotors.allocation_matrix[:, 1]
    room = np.where(column > 0, rotors.thrust_max - base, base - rotors.thrust_min) / np.abs(column)
    return float(np.min(room[np.abs(column) > 1e-12]))


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
def test_hover_gives_equal_thrusts(rotors):
    thrusts, got = _allocate(rotors, [HOVER_THRUST, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(thrusts, HOVER_THRUST / rotors.count, rtol=1e-14)
    np.testing.assert_allclose(got, [HOVER_THRUST, 0, 0, 0], atol=1e-13)


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
def test_exact_where_no_pass_has_work(rotors):
    """Commands of thrusts drawn within the bounds, kept where the allocation is sure to be exact."""
    rng = np.random.default_rng(0)
    draws = rng.uniform(rotors.thrust_min, rotors.thrust_max, (600, rotors.count))
    commands = draws @ rotors.control_matrix().T
    exact = np.asarray(jax.vmap(lambda c: allocates_exactly(rotors, c))(commands))
    assert exact.sum() >= 400  # most of them (about 87 % for quad_x and hex_x, 95 % for octo_x)
    commands = commands[exact][:200]
    thrusts = np.asarray(_batched(rotors)(commands))
    np.testing.assert_allclose(thrusts @ rotors.control_matrix().T, commands, rtol=0, atol=1e-12)
    np.testing.assert_allclose(thrusts, commands @ rotors.allocation_matrix.T, rtol=0, atol=1e-12)
    if rotors.count == 4:  # a unique solution: the very thrusts drawn
        np.testing.assert_allclose(thrusts, draws[exact][:200], rtol=0, atol=1e-12)


def test_yaw_free_mix_saturates_first():
    """PX4's order, kept: the mix without yaw is desaturated before the yaw goes in.

    These quad thrusts are within bounds, but without their yaw part rotor 2 would ask for
    15.5 N > 14.575 N: the thrust is lowered by 4 x 0.925 N, and the torques are exact.
    """
    rotors = rotor_preset("quad_x")
    command = rotors.control_matrix() @ np.array([14.5, 14.5, 10.0, 6.0])
    assert not allocates_exactly(rotors, command)
    thrusts, got = _allocate(rotors, command)
    np.testing.assert_allclose(got[0], command[0] - 4 * (15.5 - 14.575), rtol=1e-12)
    np.testing.assert_allclose(got[1:], command[1:], atol=1e-12)
    assert _inside(rotors, thrusts)


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
@pytest.mark.parametrize("torque", [[2.0, 0.0, 0.0], [1.5, -1.0, 0.0], [0.0, 1.2, 0.03]])
def test_thrust_gives_way_to_roll_and_pitch(rotors, torque):
    command = np.array([50.0, *torque])
    thrusts, got = _allocate(rotors, command)
    assert not allocates_exactly(rotors, command)
    np.testing.assert_allclose(got[1:], command[1:], atol=1e-12)  # roll, pitch (and yaw) exact
    assert 0 < command[0] - got[0] < 20  # some thrust given up, not all
    assert _inside(rotors, thrusts)
    assert np.isclose(np.max(thrusts - rotors.thrust_max), 0.0, atol=1e-12)  # no more than needed


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
@pytest.mark.parametrize("yaw", [5.0, -5.0])
def test_yaw_gives_way_at_hover(rotors, yaw):
    command = np.array([HOVER_THRUST, 0.0, 0.0, yaw])
    thrusts, got = _allocate(rotors, command)
    np.testing.assert_allclose(got[:3], command[:3], atol=1e-12)
    assert 0 < got[3] / yaw < 1  # less, same sign
    # The largest yaw at this thrust: half the rotors at 0, the other half at 2 x hover share.
    np.testing.assert_allclose(abs(got[3]), rotors.yaw_coefficient[0] * HOVER_THRUST, rtol=1e-12)
    assert _inside(rotors, thrusts)


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
def test_unreachable_roll(rotors):
    """20 N m of roll at hover: the largest roll along B's roll column, the rest exact."""
    command = np.array([HOVER_THRUST, 20.0, 0.0, 0.0])
    thrusts, got = _allocate(rotors, command)
    assert np.all(np.isfinite(thrusts)) and _inside(rotors, thrusts)
    np.testing.assert_allclose(got[[0, 2, 3]], command[[0, 2, 3]], atol=1e-12)
    np.testing.assert_allclose(got[1], _largest_roll(rotors, HOVER_THRUST), rtol=1e-12)
    if rotors.count == 4:
        # For the quad that is the most any thrusts give with T = 29.1 N: the two left
        # rotors at T / 2, the right ones at 0 (T / 2 <= thrust_max), roll = d T.
        np.testing.assert_allclose(got[1], rotors.position[0, 1] * HOVER_THRUST, rtol=1e-12)


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
def test_arbitrary_commands_stay_in_bounds(rotors):
    rng = np.random.default_rng(1)
    count = 1000
    scale = np.exp(rng.uniform(-3.0, 5.0, (count, 1)))  # from tiny to far beyond reach
    commands = np.concatenate(
        [rng.uniform(-30.0, 150.0, (count, 1)), rng.normal(0.0, 1.0, (count, 3)) * [1.0, 1.0, 0.2] * scale], axis=1
    )
    commands[:10] = [[0, 0, 0, 0], [-5, 0, 0, 0], [1e6, 0, 0, 0], [0, 1e6, 0, 0], [0, 0, -1e6, 0],
                     [0, 0, 0, 1e6], [29.1, 1e6, 1e6, 1e6], [-1e6, -1e6, 1e6, -1e6], [1e9, 1e9, 1e9, 1e9],
                     [58.3, 0, 0, 0]]  # fmt: skip
    thrusts = np.asarray(_batched(rotors)(commands))
    assert np.all(np.isfinite(thrusts))
    assert np.all(thrusts >= rotors.thrust_min) and np.all(thrusts <= rotors.thrust_max)
    got = thrusts @ rotors.control_matrix().T
    # Airmode off: the thrust is never raised above the command (nor above 0 for a negative one).
    # (To rounding: commands of 1e6 leave thrusts of ~1e-8 N where they cancel.)
    rounding = 1e-13 * np.max(np.abs(commands), axis=1) + 1e-12
    assert np.all(got[:, 0] <= np.maximum(commands[:, 0], 0.0) + rounding)


# A feasible point, a thrust-limited one and a yaw-limited one, each a few mN or mN m from
# the nearest kink (a change of the saturated set), far more than the step h.
GRADIENT_POINTS = np.array([[30.0, 0.3, -0.2, 0.05], [50.0, 1.7, -0.6, 0.07], [31.0, 0.2, 0.1, 3.0]])


@pytest.mark.parametrize("rotors", PRESETS, ids=IDS)
def test_gradient_matches_finite_differences(rotors, h=1e-4):
    exact = np.asarray(jax.vmap(lambda c: allocates_exactly(rotors, c))(GRADIENT_POINTS))
    np.testing.assert_array_equal(exact, [True, False, False])
    weights = np.random.default_rng(2).normal(size=rotors.count)

    def loss(c):
        f = allocate(rotors, c)
        return jnp.dot(weights, f) + 0.1 * jnp.sum(f**2)

    grad = np.asarray(jax.jit(jax.vmap(jax.grad(loss)))(GRADIENT_POINTS))
    # Central differences are exact for this piecewise-quadratic loss away from the kinks,
    # up to rounding.
    steps = h * np.eye(4)
    shifted = GRADIENT_POINTS[:, None, None, :] + np.stack([steps, -steps])[None]  # (3, 2, 4, 4)
    values = np.asarray(jax.jit(jax.vmap(loss))(shifted.reshape(-1, 4))).reshape(3, 2, 4)
    fd = (values[:, 0] - values[:, 1]) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-9)
    assert np.all(np.max(np.abs(grad), axis=1) > 1e-3)


def test_jit_vmap_and_dtype():
    rotors = rotor_preset("hex_x")
    batched = jax.jit(jax.vmap(lambda c: allocate(rotors, c)))
    commands = jnp.array([[HOVER_THRUST, 0, 0, 0], [50.0, 2.0, 0, 0], [0.0, 0, 0, 0]])
    thrusts = batched(commands)
    assert thrusts.shape == (3, 6) and thrusts.dtype == jnp.float64
    np.testing.assert_allclose(thrusts[1], allocate(rotors, commands[1]), rtol=0, atol=1e-14)
    single = allocate(rotors, commands.astype(jnp.float32)[1])
    assert single.dtype == jnp.float32
    np.testing.assert_allclose(single, thrusts[1], rtol=1e-5)
    assert allocate(rotors, jnp.array([29, 0, 0, 0])).dtype == jnp.float64  # integers: default float


def test_body_wrench():
    rotors = rotor_preset("octo_x")
    thrusts = jnp.linspace(1.0, 7.0, 8)
    force, torque = body_wrench(rotors, thrusts)
    control = delivered(rotors, thrusts)
    np.testing.assert_allclose(force, [0.0, 0.0, control[0]], atol=1e-14)
    np.testing.assert_allclose(torque, control[1:], atol=1e-14)
    position = np.asarray(rotors.position)
    by_hand = np.sum(np.cross(position, [0, 0, 1.0]) * np.asarray(thrusts)[:, None], axis=0)
    by_hand[2] += float(np.sum(rotors.yaw_sign * rotors.yaw_coefficient * np.asarray(thrusts)))
    np.testing.assert_allclose(torque, by_hand, atol=1e-14)
