"""Every registered id builds, passes Gymnasium's and SB3's checkers (warnings as errors) and steps."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import crazyflow_envs
from crazyflow_envs.registration import ENV_IDS

IDS = list(ENV_IDS)


def test_importing_registers_every_id():
    for env_id in IDS:
        assert env_id in gymnasium.registry
    assert crazyflow_envs.ENV_IDS is ENV_IDS


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = gymnasium.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gymnasium.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env.unwrapped, warn=True, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_make_single_episode_ends_and_reset_restarts(env_id):
    env = gymnasium.make(env_id)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    for _ in range(env.unwrapped.vec.cfg.max_episode_steps + 1):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and np.isfinite(reward)
        assert {k for k in info if k.startswith("reward_")} == {f"reward_{k}" for k, _ in env.unwrapped.vec.cfg.weights}
        if terminated or truncated:
            break
    assert terminated or truncated
    obs, _ = env.reset()
    assert env.observation_space.contains(obs)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_env_exposes_sim_freq_and_substeps(env_id):
    env = gymnasium.make_vec(env_id, num_envs=2)
    assert env.freq == 50 and env.n_substeps == 10
    assert env.sim.n_worlds == 2 and env.sim.freq == 500
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    env.close()
