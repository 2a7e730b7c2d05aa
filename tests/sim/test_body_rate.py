"""Body-rate control: the Mellinger attitude loop driven by a rate setpoint, checked on the physics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import Control, Sim
from sim.control.mellinger import body_rate2attitude
from sim.params import rpm_for_thrust
from sim.rotation import quat_to_euler


def flying_sim(**kwargs) -> Sim:
    """A drone at 1 m, its rotors spinning at the hover speed."""
    sim = Sim(control="body_rate", **kwargs)
    s, p = sim.data.states, sim.data.params
    hover_rpm = rpm_for_thrust(p.thrust_coef, p.mass * 9.81 / 4)
    s = s.replace(pos=s.pos.at[..., 2].set(1.0), rotor_vel=jnp.broadcast_to(hover_rpm, s.rotor_vel.shape))
    sim.data = sim.data.replace(states=s)
    return sim


def weight(sim: Sim) -> float:
    return float(sim.data.params.mass[0, 0, 0]) * 9.81


def fly(sim: Sim, cmd: np.ndarray, seconds: float) -> None:
    sim.body_rate_control(cmd)
    sim.step(int(seconds * sim.freq))


def test_zero_rates_at_weight_hold_the_drone_level_and_airborne():
    sim = flying_sim()
    fly(sim, np.array([[[0.0, 0.0, 0.0, weight(sim)]]], np.float32), 1.0)
    rpy = np.asarray(quat_to_euler(sim.data.states.quat))[0, 0]
    np.testing.assert_allclose(rpy, 0.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(sim.data.states.ang_vel)[0, 0], 0.0, atol=1e-3)
    assert abs(float(sim.data.states.pos[0, 0, 2]) - 1.0) < 0.1  # the thrust maps through the PWM round trip


def test_yaw_rate_is_tracked_and_turns_the_heading():
    """Yaw has no levelling term (the setpoint follows the current yaw), so the rate is held."""
    sim = flying_sim()
    fly(sim, np.array([[[0.0, 0.0, 1.0, weight(sim)]]], np.float32), 1.0)
    wz = float(sim.data.states.ang_vel[0, 0, 2])
    assert 0.8 < wz < 1.1
    yaw = float(quat_to_euler(sim.data.states.quat)[0, 0, 2])
    assert 0.5 < yaw < 1.1  # ~ the integral of the rate after the spin-up


@pytest.mark.parametrize("axis", [0, 1])
def test_roll_and_pitch_rates_tilt_the_drone_the_commanded_way(axis):
    sim = flying_sim()
    cmd = np.array([[[0.0, 0.0, 0.0, weight(sim)]]], np.float32)
    cmd[..., axis] = 2.0
    fly(sim, cmd, 0.05)
    assert float(sim.data.states.ang_vel[0, 0, axis]) > 0.2
    assert float(quat_to_euler(sim.data.states.quat)[0, 0, axis]) > 0.0
    other = 1 - axis
    assert abs(float(sim.data.states.ang_vel[0, 0, other])) < 0.2 * float(sim.data.states.ang_vel[0, 0, axis])


def test_body_rate_setpoint_levels_at_the_current_yaw():
    yaw = 0.7
    quat = jnp.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    rpyt, rate = body_rate2attitude(quat, jnp.array([0.1, -0.2, 0.3, 0.25]))
    np.testing.assert_allclose(rpyt, [0.0, 0.0, yaw, 0.25], atol=1e-6)
    np.testing.assert_allclose(rate, [0.1, -0.2, 0.3], atol=1e-7)


def test_body_rate_runs_at_its_own_frequency():
    sim = flying_sim(body_rate_freq=100)
    assert sim.control == Control.body_rate and sim.control_freq == 100
    cmd = np.array([[[0.0, 0.0, 1.0, weight(sim)]]], np.float32)
    sim.body_rate_control(cmd)
    sim.step(1)
    assert not bool(sim.controllable[0])  # the next tick is 5 sim steps later
    sim.step(4)
    assert bool(sim.controllable[0])


def test_gradient_through_body_rate_rollout_is_finite_and_matches_finite_differences():
    sim = flying_sim()
    step = sim.build_step_fn()

    def height(thrust: jax.Array) -> jax.Array:
        cmd = jnp.array([0.0, 0.0, 0.0, 1.0]) * thrust
        data = sim.data.replace(
            controls=sim.data.controls.replace(
                body_rate=sim.data.controls.body_rate.replace(staged_cmd=jnp.broadcast_to(cmd, (1, 1, 4)))
            )
        )
        return step(data, 50).states.pos[0, 0, 2]

    t0 = jnp.float32(weight(sim) * 1.1)
    g = float(jax.grad(height)(t0))
    eps = 1e-3
    fd = (float(height(t0 + eps)) - float(height(t0 - eps))) / (2 * eps)
    assert np.isfinite(g) and g > 0
    np.testing.assert_allclose(g, fd, rtol=0.05)
