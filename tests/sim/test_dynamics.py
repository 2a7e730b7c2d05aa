"""Dynamics models checked against physics: hover equilibria, free fall, torque signs per motor."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DRONES, DYNAMICS, SO_RPY, derived, hover_state
from jax.scipy.spatial.transform import Rotation

from sim.dynamics import DYNAMICS as DYNAMICS_FNS
from sim.dynamics import first_principles
from sim.params import make_params, mixing_matrix
from sim.state import make_state

#: Residual acceleration allowed at hover [m/s^2]: float32 rounding of ~10 m/s^2 terms.
HOVER_ACC_ATOL = 2e-4
#: Residual angular acceleration at hover [rad/s^2]: float32 rounding of torques / 1e-5 kg m^2.
HOVER_ANG_ACC_ATOL = 2e-2


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("drone", DRONES)
def test_hover_is_an_equilibrium(drone, dynamics):
    params, state, cmd = hover_state(drone, dynamics, n_worlds=2, n_drones=3)
    d = DYNAMICS_FNS[dynamics](state, cmd, params)
    np.testing.assert_allclose(d.vel, 0.0)
    np.testing.assert_allclose(d.ang_vel, 0.0)
    np.testing.assert_allclose(d.acc, 0.0, atol=HOVER_ACC_ATOL)
    np.testing.assert_allclose(d.ang_acc, 0.0, atol=HOVER_ANG_ACC_ATOL)
    np.testing.assert_allclose(d.rotor_acc, 0.0, atol=1e-3)


@pytest.mark.parametrize("drone", DRONES)
def test_hover_values_match_the_parameter_tables(drone):
    """The derived hover numbers of the shipped file solve the model equations they document."""
    p = make_params(drone, "first_principles", 1, 1)
    k0, k1, k2 = np.asarray(p.thrust_coef[0, 0], np.float64)
    w = derived(drone, "first_principles")["hover_rpm"]
    weight = float(p.mass[0, 0, 0]) * 9.81
    np.testing.assert_allclose(4 * (k0 + k1 * w + k2 * w * w), weight, rtol=1e-6)
    np.testing.assert_allclose(derived(drone)["weight"], weight, rtol=1e-6)
    for model in SO_RPY:
        q = make_params(drone, model, 1, 1)
        thrust = derived(drone, model)["hover_cmd_thrust"]
        np.testing.assert_allclose(float(q.thrust_offset[0, 0, 0] + q.thrust_gain[0, 0, 0] * thrust), weight, rtol=1e-5)


def test_hover_off_equilibrium_accelerates_in_the_right_direction():
    params, state, cmd = hover_state("cf2x_L250", "first_principles")
    more = DYNAMICS_FNS["first_principles"](state, cmd * 1.05, params.replace())
    assert float(more.rotor_acc.min()) > 0  # rotors spin up towards the larger command
    faster = DYNAMICS_FNS["first_principles"](state.replace(rotor_vel=cmd * 1.05), cmd * 1.05, params)
    assert float(faster.acc[0, 0, 2]) > 0


def test_free_fall_with_rotors_stopped():
    """Rotors at 0 RPM (all thrust polynomials have k0 = 0): z follows -g t^2 / 2."""
    params = make_params("cf2x_L250", "first_principles", 1, 1)
    state = make_state(1, 1, jnp.float32)
    state = state.replace(pos=state.pos.at[..., 2].set(10.0))
    d = first_principles(state, jnp.zeros((1, 1, 4)), params)
    np.testing.assert_allclose(d.acc[0, 0], [0.0, 0.0, -9.81], atol=1e-6)
    np.testing.assert_allclose(d.ang_acc, 0.0, atol=1e-6)
    np.testing.assert_allclose(d.rotor_acc, 0.0, atol=1e-6)


def single_motor_state(drone: str, motor: int, extra_rpm: float = 2000.0):
    """Hover with motor `motor` spun up by `extra_rpm`, held there (command = state)."""
    params, state, cmd = hover_state(drone, "first_principles")
    cmd = cmd.at[..., motor].add(extra_rpm)
    return params, state.replace(rotor_vel=cmd), cmd


@pytest.mark.parametrize("motor", range(4))
@pytest.mark.parametrize("drone", DRONES)
def test_roll_pitch_torque_sign_per_motor(drone, motor):
    """More thrust on a motor at body (x, y) rolls about +x if y > 0 and pitches about +y if x < 0."""
    params, state, cmd = single_motor_state(drone, motor)
    ang_acc = first_principles(state, cmd, params).ang_acc[0, 0]
    x, y, _ = np.asarray([[1, -1, 0], [-1, -1, 0], [-1, 1, 0], [1, 1, 0]][motor], float)
    assert np.sign(float(ang_acc[0])) == np.sign(y)  # tau_x = y f
    assert np.sign(float(ang_acc[1])) == -np.sign(x)  # tau_y = -x f
    mix = mixing_matrix()
    assert mix[0, motor] == np.sign(y) and mix[1, motor] == -np.sign(x)


@pytest.mark.parametrize("motor", range(4))
@pytest.mark.parametrize("drone", DRONES)
def test_yaw_torque_sign_per_motor(drone, motor):
    """Motors 0 and 2 spin counter-clockwise seen from above: their drag yaws the body clockwise (-z)."""
    params, state, cmd = single_motor_state(drone, motor)
    params = params.replace(prop_inertia=jnp.zeros_like(params.prop_inertia))  # drag torque alone
    ang_acc = first_principles(state, cmd, params).ang_acc[0, 0]
    expected = -1.0 if motor in (0, 2) else 1.0
    assert np.sign(float(ang_acc[2])) == expected


@pytest.mark.parametrize("motor", range(4))
def test_rotor_spin_up_reaction_yaws_against_the_drag(motor):
    """Spinning a motor up (W_dot > 0) yaws the body opposite to the rotor's spin, as its drag does."""
    params, state, cmd = hover_state("cf2x_L250", "first_principles")
    cmd = cmd.at[..., motor].add(2000.0)  # rotor state stays at hover: only the reaction torque differs
    params0 = params.replace(torque_coef=jnp.zeros_like(params.torque_coef))
    ang_acc = first_principles(state, cmd, params0).ang_acc[0, 0]
    assert np.sign(float(ang_acc[2])) == (-1.0 if motor in (0, 2) else 1.0)


def test_gyroscopic_torque_of_unbalanced_rotors():
    """Net rotor momentum h along +z_body under body rate w gives the torque (w_y h, -w_x h, 0)."""
    params, state, cmd = hover_state("cf2x_L250", "first_principles")
    cmd = cmd.at[..., 1].add(3000.0)  # motor 1 (M[2,1] = +1) faster: h > 0
    params = params.replace(
        torque_coef=jnp.zeros_like(params.torque_coef), J=jnp.broadcast_to(jnp.eye(3) * 1e-5, params.J.shape)
    )
    params = params.replace(J_inv=jnp.linalg.inv(params.J))
    base = first_principles(state.replace(rotor_vel=cmd), cmd, params).ang_acc
    spun = first_principles(state.replace(rotor_vel=cmd, ang_vel=jnp.array([[[1.0, 0.0, 0.0]]])), cmd, params).ang_acc
    h = float(params.prop_inertia[0, 0, 0]) * float(np.sum(mixing_matrix()[2] * cmd[0, 0])) * 2 * np.pi / 60
    assert h > 0
    np.testing.assert_allclose((spun - base)[0, 0] * 1e-5, [0.0, -1.0 * h, 0.0], rtol=1e-3, atol=1e-9)


@pytest.mark.parametrize("dynamics", SO_RPY)
def test_so_rpy_attitude_settles_at_the_dc_gain(dynamics):
    """At rest, Psi_ddot = 0 where Psi = -c/a Psi_c: the fitted steady-state gain."""
    params, state, cmd = hover_state("cf2x_L250", dynamics)
    gain = np.asarray(derived("cf2x_L250", dynamics)["rpy_dc_gain"])
    cmd_rpy = np.array([0.1, -0.05, 0.2])
    q = Rotation.from_euler("xyz", gain * cmd_rpy).as_quat()
    state = state.replace(quat=jnp.asarray(q, jnp.float32)[None, None])
    d = DYNAMICS_FNS[dynamics](state, cmd.at[..., :3].set(cmd_rpy), params)
    np.testing.assert_allclose(d.ang_acc, 0.0, atol=1e-3)


def test_disturbance_force_accelerates_the_drone():
    params, state, cmd = hover_state("cf2x_L250", "first_principles")
    state = state.replace(force=jnp.array([[[0.01, 0.0, 0.0]]]))
    d = first_principles(state, cmd, params)
    np.testing.assert_allclose(d.acc[0, 0, 0], 0.01 / float(params.mass[0, 0, 0]), rtol=1e-5)
