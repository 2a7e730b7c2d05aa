"""The held-out evaluation: one reused env gives what a new env gives."""

from __future__ import annotations

import numpy as np

from agents.evaluate import evaluate_policy, make_eval_env, run_episodes

ENV_KWARGS = {"max_episode_time": 0.6}  # 30 steps


def _policy(obs_dim: int):
    """A fixed policy that depends on the observation (neither zero nor trained)."""
    weights = np.random.default_rng(0).normal(scale=0.3, size=(obs_dim, 4)).astype(np.float32)
    return lambda obs: np.tanh(obs @ weights)


def test_a_reused_evaluation_env_gives_what_a_new_one_gives():
    env = make_eval_env("DroneReachPos-v0", 16, ENV_KWARGS)
    policy = _policy(env.observation_space.shape[0])
    fresh = evaluate_policy(policy, "DroneReachPos-v0", 16, seed=7, env_kwargs=ENV_KWARGS)
    other = run_episodes(policy, env, seed=8)  # leaves the env mid-way through other episodes
    again = [run_episodes(policy, env, seed=7) for _ in range(2)]
    env.close()
    assert fresh["episodes"] == 16 and 0 < fresh["mean_length"] <= 31
    assert other != fresh  # another seed gives other episodes: the comparison below can fail
    assert again == [fresh, fresh]
