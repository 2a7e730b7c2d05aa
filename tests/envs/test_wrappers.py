"""The vector-aware wrappers, in the autoreset modes they promise to handle."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.wrappers.vector import FilterObservation, FlattenObservation

import crazyflow_envs  # noqa: F401
from crazyflow_envs.core import reward_terms_of
from crazyflow_envs.wrappers import (
    ActionRatePenalty,
    BodyFrameObservation,
    FlattenDictObservation,
    ObsActionHistory,
    ObservationNoise,
    RewardTermWeights,
)

N = 4


def _env(mode="NextStep", **kw):
    return gymnasium.make_vec("DroneReachPos-v0", num_envs=N, autoreset_mode=mode, **kw)


def test_observation_noise_is_seeded_bounded_and_zero_noise_is_identity():
    base, _ = _env().reset(seed=0)
    a, _ = ObservationNoise(_env(), std={"pos": 0.01}, seed=1).reset(seed=0)
    b, _ = ObservationNoise(_env(), std={"pos": 0.01}, seed=1).reset(seed=0)
    np.testing.assert_array_equal(a["pos"], b["pos"])
    assert 0 < np.abs(a["pos"] - base["pos"]).max() < 0.1
    np.testing.assert_array_equal(a["vel"], base["vel"])
    z, _ = ObservationNoise(_env(), std=0.0).reset(seed=0)
    for k in base:
        np.testing.assert_array_equal(z[k], base[k])
    with pytest.raises(ValueError, match="unknown observation keys"):
        ObservationNoise(_env(), std={"altitude": 0.1})


def test_body_frame_rotates_by_the_attitude():
    env = BodyFrameObservation(_env())
    obs, _ = env.reset(seed=0)
    raw = env.env.unwrapped.state
    assert "vel_body" in obs and "vel" not in obs and "difference_to_goal_body" in obs
    assert env.observation_space.contains(obs)
    # Rotating back to the world frame recovers the original vectors; norms are preserved.
    from scipy.spatial.transform import Rotation

    world = Rotation.from_quat(obs["quat"]).apply(obs["vel_body"])
    np.testing.assert_allclose(world, np.asarray(raw.sim.states.vel[:, 0]), atol=1e-5)


def test_history_stacks_and_restarts_at_episode_boundaries():
    for mode in ("NextStep", "SameStep"):
        flatten = FlattenObservation if mode == "NextStep" else FlattenDictObservation
        env = ObsActionHistory(flatten(_env(mode, max_episode_time=0.1)), length=3)
        obs, _ = env.reset(seed=0)
        d = env.obs_dim
        assert obs.shape == (N, 3 * d + 3 * 4)
        np.testing.assert_array_equal(obs[:, :d], obs[:, 2 * d : 3 * d])  # filled with the first obs
        a = np.full((N, 4), 0.5, np.float32)
        obs, *_ = env.step(a)
        np.testing.assert_array_equal(obs[:, -4:], a)
        for _ in range(4):
            obs, r, term, trunc, info = env.step(a)
        assert (term | trunc).all()
        if mode == "NextStep":
            obs, *_ = env.step(a)  # the reset step
        else:
            final = np.stack(info["final_obs"])  # one entry per env (every env ended here)
            assert final.shape == obs.shape
            np.testing.assert_array_equal(final[:, -4:], a)
        # The returned observation starts an episode: its action history is all zeros again.
        assert np.all(obs[:, 3 * d :] == 0)
        np.testing.assert_array_equal(obs[:, :d], obs[:, 2 * d : 3 * d])
    with pytest.raises(ValueError, match="FlattenDictObservation"):
        ObsActionHistory(_env())


def test_reward_term_weights_reweight():
    env = RewardTermWeights(_env(), {"precision": 0.0, "crash": -1.0})
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros((N, 4), np.float32))
    w = env.weights
    expected = sum(w[k] * v for k, v in reward_terms_of(info).items())
    np.testing.assert_allclose(reward, expected, rtol=1e-6)
    assert w["precision"] == 0.0
    with pytest.raises(ValueError, match="unknown reward terms"):
        RewardTermWeights(_env(), {"style": 1.0})


def test_action_rate_penalty():
    plain, wrapped = _env(), ActionRatePenalty(_env(), weight=0.5)
    plain.reset(seed=0)
    wrapped.reset(seed=0)
    a = np.full((N, 4), 0.2, np.float32)
    _, r0, *_ = plain.step(a)
    _, r1, *_ = wrapped.step(a)
    np.testing.assert_allclose(r0 - r1, 0.5 * 4 * 0.04, rtol=1e-5)
    _, r0, *_ = plain.step(a)
    _, r1, *_ = wrapped.step(a)
    np.testing.assert_allclose(r0, r1, rtol=1e-6)  # unchanged action: no penalty
    with pytest.raises(ValueError):
        ActionRatePenalty(_env(), weight=-1.0)


def test_gymnasium_filter_and_flatten_compose_for_goal_relative_obs():
    env = FlattenObservation(FilterObservation(_env(), filter_keys=["difference_to_goal", "quat", "vel", "ang_vel"]))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (N, 13)


def test_flatten_dict_matches_gymnasium_order_and_flattens_final_obs():
    ours, _ = FlattenDictObservation(_env()).reset(seed=0)
    theirs, _ = FlattenObservation(_env()).reset(seed=0)
    np.testing.assert_array_equal(ours, theirs)
    env = FlattenDictObservation(_env("SameStep", max_episode_time=0.04))
    env.reset(seed=0)
    env.step(np.zeros((N, 4), np.float32))
    obs, _, _, trunc, info = env.step(np.zeros((N, 4), np.float32))
    assert trunc.all() and np.stack(info["final_obs"]).shape == obs.shape
