"""Body-rate actions in the envs, and a registered dynamics model flown through an env."""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import crazyflow_envs  # noqa: F401
from crazyflow_envs.actions import ActionScale, action_to_command, hover_thrust
from sim import Control, Dynamics


def test_body_rate_env_passes_check_env():
    env = gymnasium.make("DroneReachPos-v0", control="body_rate", dynamics="first_principles")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_body_rate_actions_map_to_rates_and_thrust_around_hover():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=2, control="body_rate", dynamics="first_principles")
    data = env.unwrapped.sim.data
    a = np.array([[[1.0, -0.5, 0.25, 0.0]], [[0.0, 0.0, 0.0, 1.0]]], np.float32)
    scale = ActionScale()
    cmd = np.asarray(action_to_command(a, data, Control.body_rate, Dynamics.first_principles, scale))
    np.testing.assert_allclose(cmd[0, 0, :3], np.array([1.0, -0.5, 0.25]) * np.array(scale.max_rate), rtol=1e-6)
    hover = np.asarray(hover_thrust(data.params, Dynamics.first_principles))[0, 0, 0]
    np.testing.assert_allclose(cmd[0, 0, 3], hover, rtol=1e-6)
    assert cmd[1, 0, 3] > hover
    env.close()


def test_zero_body_rate_action_hovers_better_than_no_thrust():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=4, control="body_rate", dynamics="first_principles")
    env.reset(seed=0)
    z0 = np.asarray(env.unwrapped.sim.data.states.pos[:, 0, 2]).copy()
    for _ in range(25):  # 0.5 s
        env.step(np.zeros((4, 4), np.float32))
    z_hover = np.asarray(env.unwrapped.sim.data.states.pos[:, 0, 2])
    env.reset(seed=0)
    for _ in range(25):
        env.step(np.tile(np.array([0.0, 0.0, 0.0, -1.0], np.float32), (4, 1)))
    z_cut = np.asarray(env.unwrapped.sim.data.states.pos[:, 0, 2])
    assert np.all(np.abs(z_hover - z0) < 0.3) and np.all(z_cut < z_hover - 0.2)  # starts with rotors at hover
    env.close()


def test_body_rate_needs_rotor_level_dynamics():
    with pytest.raises(ValueError, match="first_principles"):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=2, control="body_rate", dynamics="so_rpy")


def test_a_registered_model_flies_in_an_env():
    path = Path(__file__).resolve().parents[2] / "examples" / "dynamics" / "ground_effect.py"
    spec = importlib.util.spec_from_file_location("ground_effect_example_env", path)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
    env = gymnasium.make_vec("DroneLanding-v0", num_envs=4, dynamics="ground_effect")
    obs, _ = env.reset(seed=1)
    for _ in range(10):
        obs, reward, *_ = env.step(np.zeros((4, 4), np.float32))
    assert np.all(np.isfinite(reward)) and all(np.all(np.isfinite(v)) for v in obs.values())
    env.close()
