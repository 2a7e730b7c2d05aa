"""The Mellinger stages as standalone pure functions, bound to a drone with `sim.control.parametrize`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DRONES, derived

from sim import ConfigError
from sim.control import attitude2force_torque, force_torque2rotor_vel, parametrize, state2attitude
from sim.params import controller_table

LEVEL = jnp.array([0.0, 0.0, 0.0, 1.0])


def gains_table(drone: str) -> dict:
    return controller_table()["mellinger"][drone]


@pytest.mark.parametrize("drone", DRONES)
def test_state2attitude_at_the_setpoint_commands_the_feedforward_thrust(drone):
    ctrl = parametrize(state2attitude, drone)
    cmd = jnp.zeros(13).at[2].set(1.0)
    rpyt, integral = ctrl(jnp.array([0.0, 0.0, 1.0]), LEVEL, jnp.zeros(3), cmd)
    np.testing.assert_allclose(rpyt[:3], 0.0, atol=1e-6)
    np.testing.assert_allclose(rpyt[3], gains_table(drone)["derived"]["hover_feedforward_thrust"], rtol=1e-5)
    np.testing.assert_array_equal(integral, 0.0)


def test_state2attitude_tilts_towards_the_target_and_follows_yaw():
    ctrl = parametrize(state2attitude, "cf2x_L250")
    cmd = jnp.zeros(13).at[0].set(1.0).at[2].set(1.0)  # target 1 m ahead (+x)
    rpyt, integral = ctrl(jnp.array([0.0, 0.0, 1.0]), LEVEL, jnp.zeros(3), cmd, jnp.zeros(3), ctrl_freq=100.0)
    assert float(rpyt[1]) > 0  # pitch about +y tilts the thrust towards +x
    np.testing.assert_allclose(rpyt[jnp.array([0, 2])], 0.0, atol=1e-6)
    np.testing.assert_allclose(integral, [0.01, 0.0, 0.0], atol=1e-7)  # e_p dt at 100 Hz
    rpyt, _ = ctrl(jnp.array([0.0, 0.0, 1.0]), LEVEL, jnp.zeros(3), cmd.at[0].set(0.0).at[9].set(0.3))
    np.testing.assert_allclose(rpyt[:3], [0.0, 0.0, 0.3], atol=1e-6)


def test_state2attitude_integral_is_clipped():
    ctrl = parametrize(state2attitude, "cf2x_L250")
    limit = np.asarray(gains_table("cf2x_L250")["state2attitude"]["integral_limit"])
    cmd = jnp.zeros(13).at[:3].set(100.0)
    _, integral = ctrl(jnp.zeros(3), LEVEL, jnp.zeros(3), cmd, jnp.asarray(limit) - 1e-3)
    np.testing.assert_allclose(integral, limit, rtol=1e-6)


@pytest.mark.parametrize("drone", DRONES)
def test_attitude2force_torque_level_passes_the_thrust(drone):
    ctrl = parametrize(attitude2force_torque, drone)
    thrust = 4 * gains_table(drone)["thrust_max"] * 0.6
    ft, _ = ctrl(LEVEL, jnp.zeros(3), jnp.array([0.0, 0.0, 0.0, thrust]))
    np.testing.assert_allclose(ft[0], thrust, rtol=1e-5)
    np.testing.assert_allclose(ft[1:], 0.0, atol=1e-9)


@pytest.mark.parametrize("axis", range(3))
def test_attitude2force_torque_torque_sign_follows_the_error(axis):
    """A positive roll/pitch/yaw setpoint from level asks for a positive torque about that body axis."""
    ctrl = parametrize(attitude2force_torque, "cf2x_L250")
    cmd = jnp.array([0.0, 0.0, 0.0, 0.3]).at[axis].set(0.2)
    ft, integral = ctrl(LEVEL, jnp.zeros(3), cmd)
    assert float(ft[1 + axis]) > 0
    others = [i for i in range(3) if i != axis]
    np.testing.assert_allclose(ft[1 + np.array(others)], 0.0, atol=1e-7)


def test_attitude2force_torque_zero_thrust_gives_nothing():
    ctrl = parametrize(attitude2force_torque, "cf2x_L250")
    ft, _ = ctrl(LEVEL, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.3, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(ft, 0.0)


@pytest.mark.parametrize("drone", DRONES)
def test_force_torque2rotor_vel_at_hover_gives_the_hover_rpm(drone):
    ctrl = parametrize(force_torque2rotor_vel, drone)
    rpm = ctrl(jnp.array([derived(drone)["weight"], 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(rpm, derived(drone, "first_principles")["hover_rpm"], rtol=1e-4)


def test_force_torque2rotor_vel_inverts_the_mixing():
    g = gains_table("cf2x_L250")
    ctrl = parametrize(force_torque2rotor_vel, "cf2x_L250")
    ft = jnp.array([0.32, 2e-4, -1e-4, 5e-5])
    rpm = ctrl(ft)
    k = np.asarray(g["thrust_coef"])
    f = k[0] + k[1] * rpm + k[2] * rpm**2
    mix = np.asarray(g["mixing_matrix"])
    back = [
        f.sum(),
        g["arm_length"] * mix[0] @ f,
        g["arm_length"] * mix[1] @ f,
        g["yaw_torque_per_thrust"] * mix[2] @ f,
    ]
    np.testing.assert_allclose(back, ft, rtol=1e-3, atol=1e-8)


def test_controllers_batch_and_jit():
    ctrl = jax.jit(parametrize(state2attitude, "cf2x_L250"))
    pos = jax.random.normal(jax.random.key(0), (3, 2, 3))
    cmd = jnp.zeros((3, 2, 13)).at[..., 2].set(1.0)
    quat = jnp.broadcast_to(LEVEL, (3, 2, 4))
    rpyt, integral = ctrl(pos, quat, jnp.zeros((3, 2, 3)), cmd, jnp.zeros((3, 2, 3)))
    assert rpyt.shape == (3, 2, 4) and integral.shape == (3, 2, 3)
    single, _ = parametrize(state2attitude, "cf2x_L250")(pos[1, 0], LEVEL, jnp.zeros(3), cmd[1, 0])
    np.testing.assert_allclose(rpyt[1, 0], single, rtol=1e-5, atol=1e-6)


def test_parametrize_unknown_drone():
    with pytest.raises(ConfigError, match="drone='nope'"):
        parametrize(state2attitude, "nope")
