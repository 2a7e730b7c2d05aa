"""The `Sim` front end: shapes, start grid, hover and free fall through the full step, commands."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DRONES, DYNAMICS, SO_RPY, derived

from sim import Control, Dynamics, Integrator, Sim
from sim.params import controller_table

#: Position drift allowed over 0.2 s of an exact hover [m] (float32 residual accelerations).
HOVER_POS_ATOL = 1e-4


def preset(sim: Sim, z: float = 1.0, rotor: float = 0.0) -> None:
    """Lift every drone to height z with the rotor state at `rotor`."""
    s = sim.data.states
    sim.data = sim.data.replace(
        states=s.replace(pos=s.pos.at[..., 2].set(z), rotor_vel=jnp.full_like(s.rotor_vel, rotor))
    )


@pytest.mark.parametrize("n_worlds,n_drones", [(1, 1), (3, 1), (1, 4), (3, 4)])
def test_shapes_and_dtypes(n_worlds, n_drones):
    sim = Sim(n_worlds=n_worlds, n_drones=n_drones, control="attitude")
    sim.step(2)
    s = sim.data.states
    for name, k in (("pos", 3), ("quat", 4), ("vel", 3), ("ang_vel", 3), ("rotor_vel", 4), ("force", 3), ("torque", 3)):
        arr = getattr(s, name)
        assert arr.shape == (n_worlds, n_drones, k) and arr.dtype == jnp.float32, name
        assert arr.devices() == {jax.devices("cpu")[0]}
    assert sim.data.states_deriv.acc.shape == (n_worlds, n_drones, 3)
    assert sim.data.params.mass.shape == (n_worlds, n_drones, 1)
    assert sim.data.params.J.shape == (n_worlds, n_drones, 3, 3)
    assert sim.data.controls.attitude.staged_cmd.shape == (n_worlds, n_drones, 4)
    assert sim.data.core.steps.shape == (n_worlds, 1) and sim.data.core.steps.dtype == jnp.int32
    assert sim.time.shape == (n_worlds,) and sim.controllable.shape == (n_worlds,)
    assert sim.contacts().shape == (n_worlds,) and sim.contacts("drones").shape == (n_worlds, n_drones)
    assert sim.n_worlds == n_worlds and sim.n_drones == n_drones


def test_defaults_and_properties():
    sim = Sim()
    assert (sim.freq, sim.control_freq, sim.control) == (500, 100, Control.state)
    assert (sim.dynamics, sim.integrator, sim.drone) == (Dynamics.first_principles, Integrator.euler, "cf2x_L250")
    np.testing.assert_array_equal(sim.data.states.quat[0, 0], [0, 0, 0, 1])
    assert Sim(control="attitude").control_freq == 500
    assert Sim(control="attitude", attitude_freq=250).control_freq == 250


@pytest.mark.parametrize("n_drones", [2, 4, 9, 10])
def test_drones_start_on_a_grid_one_metre_apart(n_drones):
    pos = np.asarray(Sim(n_worlds=2, n_drones=n_drones).data.states.pos)
    np.testing.assert_array_equal(pos[0], pos[1])
    xy = pos[0, :, :2]
    np.testing.assert_array_equal(pos[0, :, 2], 0.0)
    np.testing.assert_array_equal(xy, np.round(xy))  # integer metres
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(n_drones) * 1e9
    np.testing.assert_allclose(dist.min(axis=1), 1.0)  # every drone has a neighbour exactly 1 m away
    assert len({tuple(p) for p in xy}) == n_drones
    np.testing.assert_array_equal(xy[0], [0, 0])
    radii = np.linalg.norm(xy, axis=1)
    assert np.all(np.diff(radii) >= -1e-9)  # nearest points to the origin first


@pytest.mark.parametrize("drone", DRONES)
def test_rotor_vel_hover_through_the_step(drone):
    sim = Sim(n_worlds=2, drone=drone, control="rotor_vel")
    rpm = derived(drone, "first_principles")["hover_rpm"]
    preset(sim, rotor=rpm)
    sim.rotor_vel_control(np.full((2, 1, 4), rpm, np.float32))
    sim.step(100)
    s = sim.data.states
    np.testing.assert_allclose(s.pos[..., 2], 1.0, atol=HOVER_POS_ATOL)
    np.testing.assert_allclose(s.rotor_vel, rpm, rtol=1e-6)
    np.testing.assert_allclose(s.quat[..., 3], 1.0, atol=1e-6)
    np.testing.assert_allclose(sim.data.states_deriv.acc, 0.0, atol=2e-4)


@pytest.mark.parametrize("dynamics", SO_RPY)
@pytest.mark.parametrize("drone", DRONES)
def test_so_rpy_hover_through_the_step(drone, dynamics):
    sim = Sim(n_worlds=2, drone=drone, dynamics=dynamics, control="attitude")
    thrust = derived(drone, dynamics)["hover_cmd_thrust"]
    preset(sim, rotor=thrust if dynamics != "so_rpy" else 0.0)
    sim.attitude_control(np.tile(np.float32([0, 0, 0, thrust]), (2, 1, 1)))
    sim.step(100)
    np.testing.assert_allclose(sim.data.states.pos[..., 2], 1.0, atol=HOVER_POS_ATOL)
    np.testing.assert_allclose(sim.data.controls.attitude.cmd[..., 3], thrust, rtol=1e-6)


def hover_z_offset(drone: str, dynamics: str) -> float:
    return controller_table()["mellinger"][drone]["derived"]["hover_z_offset"][dynamics]


def state_hover(drone: str, dynamics: str, z_ref: float = 1.0) -> Sim:
    """State control holding z_ref, started at the predicted equilibrium with the z integral saturated."""
    sim = Sim(n_worlds=1, drone=drone, dynamics=dynamics, control="state")
    offset = hover_z_offset(drone, dynamics)
    rotor = derived(drone, "first_principles")["hover_rpm"] if dynamics == "first_principles" else 0.0
    if dynamics in ("so_rpy_rotor", "so_rpy_rotor_drag"):
        rotor = derived(drone, dynamics)["hover_cmd_thrust"]
    preset(sim, z=z_ref + offset, rotor=rotor)
    limit = controller_table()["mellinger"][drone]["state2attitude"]["integral_limit"][2]
    ctrl = sim.data.controls.state
    sim.data = sim.data.replace(
        controls=sim.data.controls.replace(
            state=ctrl.replace(pos_err_i=ctrl.pos_err_i.at[..., 2].set(np.sign(-offset) * limit))
        )
    )
    cmd = np.zeros((1, 1, 13), np.float32)
    cmd[..., 2] = z_ref
    sim.state_control(cmd)
    return sim


def check_state_hover(drone: str, dynamics: str) -> None:
    sim = state_hover(drone, dynamics)
    sim.step(2000)  # 4 s: the attitude and rotor transients die out
    s = sim.data.states
    np.testing.assert_allclose(s.pos[0, 0, 2] - 1.0, hover_z_offset(drone, dynamics), atol=1.5e-3)
    np.testing.assert_allclose(s.pos[0, 0, :2], 0.0, atol=1e-3)
    np.testing.assert_allclose(s.vel, 0.0, atol=2e-3)


@pytest.mark.parametrize(
    "drone,dynamics", [("cf2x_L250", d) for d in DYNAMICS] + [(d, "first_principles") for d in DRONES[1:]]
)
def test_state_control_hover_offset(drone, dynamics):
    check_state_hover(drone, dynamics)


@pytest.mark.slow
@pytest.mark.parametrize("dynamics", SO_RPY)
@pytest.mark.parametrize("drone", DRONES[1:])
def test_state_control_hover_offset_all_drones(drone, dynamics):
    check_state_hover(drone, dynamics)


@pytest.mark.slow
def test_state_control_z_integral_saturates_from_rest():
    """From a start on the floor, the z integral saturates and the drone settles at the predicted offset."""
    sim = Sim(n_worlds=1, control="state")
    cmd = np.zeros((1, 1, 13), np.float32)
    cmd[..., 2] = 1.0
    sim.state_control(cmd)
    sim.step(15_000)  # 30 s
    limit = controller_table()["mellinger"]["cf2x_L250"]["state2attitude"]["integral_limit"][2]
    np.testing.assert_allclose(sim.data.controls.state.pos_err_i[0, 0, 2], limit, rtol=1e-6)
    np.testing.assert_allclose(
        sim.data.states.pos[0, 0, 2] - 1.0, hover_z_offset("cf2x_L250", "first_principles"), atol=2e-3
    )


def test_free_fall_with_motors_at_their_minimum():
    """rotor_vel control clips a zero command to thrust_min per motor: z = z0 - (g - 4 f_min / m) t^2 / 2."""
    drone = "cf2x_L250"
    sim = Sim(drone=drone, control="rotor_vel")
    rpm_min = derived(drone, "first_principles")["rpm_cmd_min"]
    preset(sim, z=5.0, rotor=rpm_min)
    p = sim.data.params  # no air drag, so that the fall is a parabola
    sim.data = sim.data.replace(params=p.replace(drag_matrix=jnp.zeros_like(p.drag_matrix)))
    sim.rotor_vel_control(np.zeros((1, 1, 4)))
    n = 250
    sim.step(n)
    t = n / sim.freq
    acc = 9.81 * (1.0 - derived(drone)["thrust_to_weight_min"])
    # Explicit Euler lags the exact parabola by acc t dt / 2.
    np.testing.assert_allclose(sim.data.states.pos[0, 0, 2], 5.0 - 0.5 * acc * t * t, atol=acc * t / sim.freq)
    np.testing.assert_allclose(sim.data.states.vel[0, 0, 2], -acc * t, rtol=1e-4)
    np.testing.assert_allclose(sim.data.controls.rotor_vel.cmd, rpm_min, rtol=1e-5)


def test_floor_stops_a_falling_drone():
    sim = Sim(n_worlds=2, control="rotor_vel")
    preset(sim, z=0.05)
    sim.step(200)
    np.testing.assert_allclose(sim.data.states.pos[..., 2], -0.001, atol=1e-6)
    np.testing.assert_array_equal(sim.data.states.vel, 0.0)
    assert bool(jnp.all(sim.contacts()))


def test_contacts_floor_and_drones():
    sim = Sim(n_worlds=2, n_drones=2, control="attitude")
    assert bool(jnp.all(sim.contacts()))  # on the floor
    preset(sim, z=1.0)
    assert not bool(jnp.any(sim.contacts()))
    pos = sim.data.states.pos.at[1, 1].set(sim.data.states.pos[1, 0] + jnp.array([0.05, 0.0, 0.0]))
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=pos))
    np.testing.assert_array_equal(sim.contacts(), [False, True])
    np.testing.assert_array_equal(sim.contacts("drone:1"), [False, True])
    with pytest.raises(ValueError, match="body"):
        sim.contacts("drone:7")


def test_state_command_is_staged_until_the_controller_ticks():
    sim = Sim(n_worlds=1, control="state")  # state controller every 5 sim steps
    assert bool(sim.controllable[0])
    sim.step(1)
    assert not bool(sim.controllable[0])
    cmd = np.zeros((1, 1, 13), np.float32)
    cmd[..., 2] = 1.0
    sim.state_control(cmd)
    sim.step(4)  # sim steps 1..4
    np.testing.assert_array_equal(sim.data.controls.state.cmd, 0.0)  # still the old command
    assert bool(sim.controllable[0])
    sim.step(1)  # sim step 5: the controller ticks
    np.testing.assert_array_equal(sim.data.controls.state.cmd[..., 2], 1.0)
    np.testing.assert_array_equal(sim.data.controls.state.steps, [[5]])
    assert not bool(sim.controllable[0])


def test_reset_restores_defaults():
    sim = Sim(n_worlds=2, control="attitude")
    sim.attitude_control(np.tile(np.float32([0.1, 0, 0, 0.4]), (2, 1, 1)))
    sim.step(50)
    sim.reset()
    for a, b in zip(jax.tree.leaves(sim.data), jax.tree.leaves(sim.default_data), strict=True):
        if not jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            np.testing.assert_array_equal(a, b)


def test_step_pipeline_is_editable():
    sim = Sim(n_worlds=1, control="rotor_vel")
    preset(sim, z=0.01)
    assert list(sim.step_pipeline)[-3:] == ["integrate", "clip_floor", "increment_steps"]
    del sim.step_pipeline["clip_floor"]
    sim.build_step_fn()
    sim.step(50)
    assert float(sim.data.states.pos[0, 0, 2]) < -0.02  # falls through the floor without the clip


@pytest.mark.parametrize("n_worlds", [3, 300])  # packed small-batch step, and the plain one
def test_a_second_sim_does_not_recompile(n_worlds):
    a = Sim(n_worlds=n_worlds, control="attitude", dynamics="so_rpy", integrator="rk4")
    a.step(7)
    a.data.states.pos.block_until_ready()
    sizes = a._step._cache_size(), a._packed_step._cache_size()
    assert sum(sizes) >= 1
    b = Sim(n_worlds=n_worlds, control="attitude", dynamics="so_rpy", integrator="rk4")
    assert b._step is a._step and b._packed_step is a._packed_step
    b.step(7)
    b.data.states.pos.block_until_ready()
    assert (b._step._cache_size(), b._packed_step._cache_size()) == sizes
    c = Sim(n_worlds=n_worlds, control="attitude", dynamics="so_rpy", integrator="euler")
    assert c._step is not a._step


def test_float64_when_enabled():
    with jax.enable_x64(True):
        sim = Sim(n_worlds=2, control="state")
        cmd = np.zeros((2, 1, 13))
        cmd[..., 2] = 1.0
        sim.state_control(cmd)
        sim.step(250)
        assert sim.data.states.pos.dtype == jnp.float64 and sim.data.params.mass.dtype == jnp.float64
        assert bool(jnp.all(jnp.isfinite(sim.data.states.pos)))
        assert float(sim.data.states.pos[0, 0, 2]) > 0
