"""The SB3 adapter's contract: terminal observations, truncation flags, seeding, reset, SB3 wrappers."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize

from agents.vec_env import SB3VecEnv, make_sb3_vec_env

N = 4


def test_terminal_observation_and_time_limit_flag():
    env = make_sb3_vec_env("DroneReachPos-v0", N, seed=0, max_episode_time=0.1)  # 5 steps
    obs = env.reset()
    assert obs.shape == (N, env.observation_space.shape[0]) and obs.dtype == np.float32
    zero = np.zeros((N, 4), np.float32)
    for i in range(5):
        prev = obs
        obs, reward, dones, infos = env.step(zero)
        if i < 4:
            assert not dones.any() and all(info == {} for info in infos)
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.shape == obs.shape[1:]
        # The terminal observation continues the episode; the returned one starts a new episode.
        assert np.linalg.norm(term[-3:] - prev[i, -3:]) < 0.3
        assert not np.allclose(term, obs[i])


def test_crash_is_not_a_time_limit():
    env = make_sb3_vec_env(
        "DroneReachPos-v0",
        N,
        seed=0,
        pos_min=[0, 0, 0.05],
        pos_max=[0, 0, 0.05],
        vel_min=[0, 0, 0],
        vel_max=[0, 0, 0],
        max_start_angle=0.0,
    )
    env.reset()
    down = np.tile(np.array([0, 0, 0, -1], np.float32), (N, 1))
    for _ in range(50):
        _, reward, dones, infos = env.step(down)
        if dones.any():
            break
    assert dones.all()
    assert all(info["TimeLimit.truncated"] is False for info in infos)
    assert np.all(reward < -5)  # the crash penalty


def test_seed_reproduces_and_differs():
    def first_obs(seed):
        env = make_sb3_vec_env("DroneReachPos-v0", N)
        env.seed(seed)
        return env.reset()

    np.testing.assert_array_equal(first_obs(3), first_obs(3))
    assert not np.allclose(first_obs(3), first_obs(4))


def test_step_before_reset_raises():
    env = make_sb3_vec_env("DroneReachPos-v0", N)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((N, 4), np.float32))


def test_sb3_wrappers_stack_on_top():
    env = VecNormalize(VecMonitor(VecCheckNan(make_sb3_vec_env("DroneReachPos-v0", N, seed=1), raise_exception=True)))
    obs = env.reset()
    for _ in range(20):
        obs, reward, dones, infos = env.step(np.random.default_rng(0).uniform(-1, 1, (N, 4)).astype(np.float32))
    assert np.all(np.isfinite(obs)) and obs.shape[0] == N


def test_rejects_wrong_autoreset_mode_and_unknown_ids():
    import gymnasium

    with pytest.raises(ValueError, match="SameStep"):
        SB3VecEnv(gymnasium.make_vec("DroneReachPos-v0", num_envs=2))
    with pytest.raises(ValueError, match="not registered"):
        make_sb3_vec_env("DroneTeleport-v0", 2)
