"""Batched rollouts: shapes, dtypes, containment, autoreset in every mode, determinism, isolation."""

from __future__ import annotations

import gymnasium
import jax
import numpy as np
import pytest

import crazyflow_envs  # noqa: F401
from crazyflow_envs.vector_info import per_env_lists

N = 4


def _rollout(env, n_steps, seed, actions_seed=0):
    rng = np.random.default_rng(actions_seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for _ in range(n_steps):
        out = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        trace.append(out)
    return trace


def test_rollout_shapes_dtypes_and_containment():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(30):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert reward.shape == (N,) and reward.dtype == np.float32
        assert term.shape == (N,) and term.dtype == bool and trunc.dtype == bool
        assert info["is_success"].shape == (N,)
        assert all(
            info[f"reward_{k}"].shape == info[f"_reward_{k}"].shape == (N,) for k, _ in env.unwrapped.cfg.weights
        )
    env.close()


def test_episode_length_limit_truncates():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, max_episode_time=0.2)  # 10 steps
    env.reset(seed=0)
    zero = np.zeros((N, 4), np.float32)
    for _i in range(9):
        _, _, term, trunc, _ = env.step(zero)
        assert not trunc.any()
    _, _, term, trunc, _ = env.step(zero)
    assert (trunc | term).all() and trunc.any()


def test_next_step_autoreset_returns_reset_obs_with_zero_reward():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, max_episode_time=0.1)  # 5 steps
    env.reset(seed=1)
    zero = np.zeros((N, 4), np.float32)
    for _ in range(5):
        obs, reward, term, trunc, _ = env.step(zero)
    assert trunc.all()
    last_pos = obs["pos"].copy()
    obs, reward, term, trunc, info = env.step(zero)
    assert np.all(reward == 0.0) and not term.any() and not trunc.any()
    assert not np.allclose(obs["pos"], last_pos)  # a fresh start state, not the stepped one
    assert np.all(env.unwrapped.state.steps == 0)


def test_same_step_autoreset_puts_final_obs_in_info():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, max_episode_time=0.1, autoreset_mode="SameStep")
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    env.reset(seed=1)
    zero = np.zeros((N, 4), np.float32)
    for _ in range(4):
        obs, *_ = env.step(zero)
    prev_pos = obs["pos"]
    obs, reward, term, trunc, info = env.step(zero)
    assert trunc.all() and info["_final_obs"].all()
    final_pos = np.stack([f["pos"] for f in info["final_obs"]])  # one observation per env, as SyncVectorEnv
    # The final observation continues the trajectory; the returned one is a fresh reset.
    assert np.all(np.linalg.norm(final_pos - prev_pos, axis=-1) < 0.2)
    assert not np.allclose(obs["pos"], final_pos)
    assert np.all(reward != 0.0)  # computed on the stepped state, not zeroed
    assert np.all(env.unwrapped.state.steps == 0)


def test_reward_of_ending_step_is_computed_before_reset():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, max_episode_time=0.1, autoreset_mode="SameStep")
    env.reset(seed=2)
    zero = np.zeros((N, 4), np.float32)
    for _ in range(5):
        _, reward, _, trunc, info = env.step(zero)
    goal = env.unwrapped.state.task["goal"]  # already the new episode's goal
    final = np.stack([f["difference_to_goal"] for f in info["final_obs"]])  # every env ended here
    dist_final = np.linalg.norm(final, axis=-1)
    np.testing.assert_allclose(info["final_info"]["reward_distance"], np.exp(-2 * dist_final), rtol=1e-4)
    assert goal.shape == (N, 3)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_same_seed_same_1000_step_trajectory(mode):
    def run():
        env = gymnasium.make_vec("DroneReachPos-v0", num_envs=3, max_episode_time=1.0, autoreset_mode=mode)
        trace = _rollout(env, 1000, seed=7)
        env.close()
        return trace

    a, b = run(), run()
    for x, y in zip(a, b, strict=False):
        for lx, ly in zip(jax.tree.leaves(per_env_lists(x)), jax.tree.leaves(per_env_lists(y)), strict=True):
            np.testing.assert_array_equal(lx, ly)


def test_different_seeds_differ_and_goals_follow_the_seed():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N)
    obs1, _ = env.reset(seed=1)
    obs2, _ = env.reset(seed=2)
    obs3, _ = env.reset(seed=1)
    assert not np.allclose(obs1["difference_to_goal"], obs2["difference_to_goal"])
    np.testing.assert_array_equal(obs1["difference_to_goal"], obs3["difference_to_goal"])


def test_jax_outputs_return_jax_arrays():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, jax_outputs=True)
    obs, _ = env.reset(seed=0)
    assert isinstance(obs["pos"], jax.Array)
    obs, reward, *_ = env.step(np.zeros((N, 4), np.float32))
    assert isinstance(reward, jax.Array)


def test_masked_reset_touches_only_masked_envs():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, autoreset_mode="Disabled")
    env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.zeros((N, 4), np.float32))
    mask = np.array([True, False, True, False])
    new, _ = env.reset(options={"reset_mask": mask})
    for k in obs:
        np.testing.assert_array_equal(new[k][~mask], obs[k][~mask])
        assert not np.allclose(new[k][mask], obs[k][mask]) or k == "quat"


@pytest.mark.parametrize("env_id", ["DroneReachPos-v0", "DroneLanding-v0", "DroneFigureEightTrajectory-v0"])
def test_reset_of_every_world_is_the_all_true_mask(env_id):
    """`reset_worlds(mask=None)` (what `reset()` runs: one sampler compiled) gives the state an all-True mask gives."""
    from crazyflow_envs import core

    n = 256  # from here on a mask may take the few-worlds sampler; None never does
    env = gymnasium.make_vec(env_id, num_envs=n)
    env.reset(seed=4)
    for _ in range(3):
        env.step(np.full((n, 4), 0.3, np.float32))
    cfg, state, default = env.unwrapped.cfg, env.unwrapped.state, env.unwrapped.sim.default_data
    every = jax.jit(core.reset_worlds, static_argnums=0)
    by_none, by_mask = every(cfg, state, default, None), every(cfg, state, default, jax.numpy.ones(n, bool))
    assert jax.tree.structure(by_none) == jax.tree.structure(by_mask)
    for a, b in zip(jax.tree.leaves(by_none), jax.tree.leaves(by_mask), strict=True):
        if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("n_reset", [1, 7, 100])  # up to n // 16 = 16: only those worlds are resampled
def test_autoreset_samples_fresh_episodes_in_exactly_the_reset_worlds(n_reset):
    from crazyflow_envs import core

    n = 256
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=n)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.full((n, 4), 0.3, np.float32))
    before = env.unwrapped.state
    mask = np.zeros(n, bool)
    mask[np.random.default_rng(n_reset).choice(n, n_reset, replace=False)] = True
    after = core.reset_worlds(env.unwrapped.cfg, before, env.unwrapped.sim.default_data, jax.numpy.asarray(mask))
    for name in ("pos", "vel", "quat", "ang_vel"):
        old, new = (np.asarray(getattr(s.sim.states, name))[:, 0] for s in (before, after))
        np.testing.assert_array_equal(new[~mask], old[~mask])
        assert not np.any(np.all(new[mask] == old[mask], axis=-1))
    np.testing.assert_array_equal(np.asarray(after.task["goal"])[~mask], np.asarray(before.task["goal"])[~mask])
    np.testing.assert_array_equal(np.asarray(after.steps), np.where(mask, 0, np.asarray(before.steps)))
    # The fresh episodes come from the reset ranges, and every world gets its own.
    pos, vel, goal = (
        np.asarray(x)[mask] for x in (after.sim.states.pos[:, 0], after.sim.states.vel[:, 0], after.task["goal"])
    )
    assert np.all((pos >= [-1, -1, 1]) & (pos <= [1, 1, 2])) and np.all(np.abs(vel) <= 0.5)
    assert np.all((goal >= [-1, -1, 0.5]) & (goal <= [1, 1, 1.5]))
    assert len(np.unique(pos[:, 0])) == n_reset and len(np.unique(goal[:, 0])) == n_reset
    quat = np.asarray(after.sim.states.quat[:, 0])[mask]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-6)
    cos_tilt = 1 - 2 * (quat[:, 0] ** 2 + quat[:, 1] ** 2)  # z of the body z axis
    assert np.all(cos_tilt >= np.cos(0.2) - 1e-6)


@pytest.mark.parametrize("env_id", ["DroneReachPos-v0", "DroneLanding-v0"])
def test_state_shape_before_reset_is_the_reset_state_shape(env_id):
    """What a trainer compiles ahead from (agents.jax_training) is exactly the state the reset gives."""
    env = gymnasium.make_vec(env_id, num_envs=3).unwrapped
    ahead = env.state_shape
    env.reset(seed=0)
    after = jax.eval_shape(lambda s: s, env.state)
    assert jax.tree.structure(ahead) == jax.tree.structure(after)
    for a, b in zip(jax.tree.leaves(ahead), jax.tree.leaves(after), strict=True):
        assert (a.shape, a.dtype, a.weak_type) == (b.shape, b.dtype, b.weak_type)
    env.close()
