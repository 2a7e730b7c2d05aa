"""The dynamics-model registry and a user model (examples/dynamics/ground_effect.py) run like built-ins."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_fused import F32_TOL, assert_close, perturbed

from sim import ConfigError, Control, Sim
from sim.dynamics import first_principles, so_rpy
from sim.models import DynamicsModel, dynamics_model, register_dynamics
from sim.rotation import quat_to_matrix
from sim.stages import make_refresh_deriv
from sim.step import compile_step

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "dynamics" / "ground_effect.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("ground_effect_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ground_effect_lifts_a_drone_near_the_floor(example):
    heights = example.main()
    assert heights["ground_effect"] > heights["first_principles"] + 0.01


def test_ground_effect_adds_the_cheeseman_bennett_thrust(example):
    sim = Sim(dynamics="ground_effect", control="attitude", n_worlds=3)
    z = jnp.array([0.01, 0.05, 0.5]).reshape(3, 1)
    s = sim.data.states
    s = s.replace(pos=s.pos.at[..., 2].set(z), rotor_vel=jnp.full_like(s.rotor_vel, 15000.0))
    p, cmd = sim.data.params, jnp.full((3, 1, 4), 15000.0)
    extra = example.ground_effect(s, cmd, p).acc - first_principles(s, cmd, p).acc
    ratio = example.PROP_RADIUS / (4 * jnp.maximum(z, example.PROP_RADIUS))
    tc, r = p.thrust_coef, s.rotor_vel
    thrust = jnp.sum(tc[..., 0:1] + tc[..., 1:2] * r + tc[..., 2:3] * r * r, axis=-1, keepdims=True)
    expected = (1 / (1 - ratio**2) - 1)[..., None] * thrust / p.mass * quat_to_matrix(s.quat)[..., :, 2]
    # `extra` is a difference of two ~10 m/s^2 accelerations: float32 rounding of ~1e-6
    np.testing.assert_allclose(extra, expected, rtol=1e-4, atol=2e-6)


def test_user_model_runs_in_the_fused_kernel_like_the_xla_step(example):
    sim = Sim(dynamics="ground_effect", control="attitude", n_worlds=3, n_drones=2, integrator="rk4")
    s = sim.data.states
    sim.data = sim.data.replace(states=s.replace(pos=s.pos.at[..., 2].set(0.05)))
    sim.attitude_control(np.tile(np.array([0.05, -0.02, 0.1, 0.3], np.float32), (3, 2, 1)))
    stages, finalize = tuple(sim.step_pipeline.values()), make_refresh_deriv(sim.dynamics)
    fused, xla = compile_step(stages, finalize, "interpret"), compile_step(stages, finalize, "xla")
    data = perturbed(sim)
    assert_close(fused(data, 20), xla(data, 20), F32_TOL)


def test_gradient_flows_through_a_user_model(example):
    sim = Sim(dynamics="ground_effect", control="attitude")
    step = sim.build_step_fn()
    s = sim.data.states
    start = sim.data.replace(states=s.replace(pos=s.pos.at[..., 2].set(0.03)))

    def height(thrust: jax.Array) -> jax.Array:
        cmd = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0]) * thrust, (1, 1, 4))
        att = start.controls.attitude.replace(staged_cmd=cmd)
        return step(start.replace(controls=start.controls.replace(attitude=att)), 40).states.pos[0, 0, 2]

    t0 = jnp.float32(0.3)
    g = float(jax.grad(height)(t0))
    eps = 2e-3
    fd = (float(height(t0 + eps)) - float(height(t0 - eps))) / (2 * eps)
    assert np.isfinite(g) and g > 0
    np.testing.assert_allclose(g, fd, rtol=0.05)


def test_registry_refuses_bad_models():
    first_principles = dynamics_model("first_principles").deriv
    with pytest.raises(ConfigError, match="built-in"):
        register_dynamics(DynamicsModel("so_rpy", first_principles, Control.rotor_vel, "first_principles"))
    with pytest.raises(ConfigError, match="deriv must be a function"):
        DynamicsModel("plain", None, Control.rotor_vel, "first_principles")
    with pytest.raises(ConfigError, match="command"):
        DynamicsModel("odd", first_principles, Control.state, "first_principles")
    with pytest.raises(ValueError):
        DynamicsModel("odd", first_principles, Control.rotor_vel, "no_such_table")
    with pytest.raises(ConfigError, match="first_principles, so_rpy"):
        Sim(dynamics="no_such_model")


def test_attitude_level_model_refuses_rotor_level_control():
    model = register_dynamics(DynamicsModel("so_rpy_copy", lambda s, c, p: so_rpy(s, c, p), Control.attitude, "so_rpy"))
    assert model.controls() == (Control.state, Control.attitude)
    for control in ("body_rate", "force_torque", "rotor_vel"):
        with pytest.raises(ConfigError, match="rotor-level"):
            Sim(dynamics="so_rpy_copy", control=control)
    sim = Sim(dynamics="so_rpy_copy", control="attitude")
    ref = Sim(dynamics="so_rpy", control="attitude")
    for s in (sim, ref):
        s.attitude_control(np.array([[[0.1, 0.0, 0.0, 0.4]]], np.float32))
        s.step(20)
    # a registered model runs exactly like the built-in one it wraps
    np.testing.assert_array_equal(np.asarray(sim.data.states.pos), np.asarray(ref.data.states.pos))


@pytest.mark.parametrize("dynamics", ["first_principles", "so_rpy_rotor"])
def test_hover_rotor_state_holds_a_drone_in_the_air(dynamics):
    """Rotors (or the lagged thrust) at the model's hover state and its hover command: the drone hovers."""
    from sim.models import in_hover

    control = "attitude"
    sim = Sim(dynamics=dynamics, control=control)
    data = in_hover(sim.data, dynamics)
    data = data.replace(states=data.states.replace(pos=data.states.pos.at[..., 2].set(1.0)))
    sim.data = data
    thrust = float(dynamics_model(dynamics).hover_thrust(sim.data.params)[0, 0, 0])
    sim.attitude_control(np.array([[[0.0, 0.0, 0.0, thrust]]], np.float32))
    sim.step(50)  # 0.1 s: from rest the rotors would still be spinning up
    assert abs(float(sim.data.states.vel[0, 0, 2])) < 0.05
