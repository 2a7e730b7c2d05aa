"""The controller registry: a registered law runs in its level's stage, on XLA and fused; bad use is a ConfigError."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from sim import Control, Sim
from sim.config import ConfigError
from sim.controllers import ControllerModel, controller_model, register_controller

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "control" / "speed_limited.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("example_speed_limited", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # registers "speed_limited"
    return module


@pytest.mark.integration
def test_registered_law_caps_the_speed_the_mellinger_law_does_not(example):
    pos, peak = example.fly_to("speed_limited", (1.0, 0.0, 1.0), seconds=5.0)
    _, mellinger_peak = example.fly_to(None, (1.0, 0.0, 1.0), seconds=5.0)
    assert peak < example.V_MAX + 0.15
    assert mellinger_peak > 2 * example.V_MAX
    assert abs(pos[0] - 1.0) < 0.1 and abs(pos[1]) < 0.01 and pos[2] > 0.7


def test_the_stage_runs_the_law(example):
    sim = Sim(control="state", controller="speed_limited")
    stage = sim.step_pipeline["state_control"]
    assert stage is not Sim(control="state").step_pipeline["state_control"]
    assert list(sim.step_pipeline)[:4] == ["state_control", "attitude_control", "force_torque_control",
                                           "rotor_vel_control"]  # fmt: skip
    assert Sim(control="state", controller="speed_limited").step_pipeline["state_control"] is stage  # cached


def test_the_fused_kernel_runs_the_registered_law_like_the_xla_step(example):
    """The kernel's twin runs the law (not Mellinger's): Pallas' interpreter against the XLA step."""
    from test_fused import F32_TOL, assert_close, perturbed

    from sim.stages import make_refresh_deriv
    from sim.step import compile_step

    sim = Sim(control="state", controller="speed_limited", n_worlds=3)
    sim.state_control(np.tile(np.array([2.0, 0, 1.5] + [0.0] * 10, np.float32), (3, 1, 1)))
    stages, finalize = tuple(sim.step_pipeline.values()), make_refresh_deriv(sim.dynamics)
    fused, xla = compile_step(stages, finalize, "interpret"), compile_step(stages, finalize, "xla")
    data = perturbed(sim)
    assert_close(fused(data, 30), xla(data, 30), F32_TOL)
    ref = Sim(control="state", n_worlds=3)
    ref.data = data
    ref.step(30)
    fused_vel = np.asarray(fused(data, 30).states.vel)
    assert not np.allclose(fused_vel, np.asarray(ref.data.states.vel), atol=1e-4)  # not the Mellinger law


def test_bad_use_is_a_config_error(example):
    with pytest.raises(ConfigError, match="controller='nope' is not registered.*speed_limited"):
        Sim(control="state", controller="nope")
    with pytest.raises(ConfigError, match="replaces the state law.*control='attitude'"):
        Sim(control="attitude", controller="speed_limited")
    with pytest.raises(ConfigError, match="command must be one of"):
        ControllerModel("x", Control.rotor_vel, example.speed_limited)
    with pytest.raises(ConfigError, match="built-in cascade"):
        register_controller(ControllerModel("mellinger", Control.state, example.speed_limited))
    assert controller_model("speed_limited").law is example.speed_limited
    np.testing.assert_equal(Sim(control="state").controller, None)


def test_an_env_flies_with_a_registered_controller(example):
    import gymnasium

    import crazyflow_envs  # noqa: F401  (registers the ids)

    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=2, control="state", controller="speed_limited")
    assert env.sim.controller == "speed_limited"
    assert env.sim.step_pipeline["state_control"].__name__ == "speed_limited_state_control"
    obs, _ = env.reset(seed=0)
    obs, reward, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert np.all(np.isfinite(reward))
    with pytest.raises(ConfigError, match="controller='nope' is not registered"):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=2, control="state", controller="nope")
