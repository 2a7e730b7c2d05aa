"""Bad input to the envs: a clear error naming the argument, or documented clipping, and no leaks."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import crazyflow_envs  # noqa: F401

N = 4


@pytest.fixture(scope="module")
def env():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N)
    yield env
    env.close()


@pytest.mark.parametrize("shape", [(N,), (N, 3), (N + 1, 4), (4, N, 1)])
def test_wrong_action_shape(env, shape):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(np.zeros(shape, np.float32))


def test_wrong_action_dtype(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="numeric"):
        env.step(np.full((N, 4), "a"))


def test_nan_action_in_one_env_changes_no_other_env(env):
    actions = np.random.default_rng(0).uniform(-1, 1, (N, 4)).astype(np.float32)
    env.reset(seed=5)
    ref = [env.step(actions)[0] for _ in range(5)]
    env.reset(seed=5)
    bad = actions.copy()
    bad[1, 2] = np.nan
    bad[2, 0] = np.inf
    out = [env.step(bad) for _ in range(5)]
    for (obs, *_), ref_obs in zip(out, ref, strict=False):
        for k in obs:
            np.testing.assert_array_equal(obs[k][[0, 3]], ref_obs[k][[0, 3]])
            assert np.all(np.isfinite(obs[k]))
    info = out[-1][4]
    np.testing.assert_array_equal(info["action_nonfinite"], [False, True, True, False])


def test_out_of_range_actions_are_clipped(env):
    env.reset(seed=5)
    a = env.step(np.full((N, 4), 1.0, np.float32))[0]
    env.reset(seed=5)
    b = env.step(np.full((N, 4), 100.0, np.float32))[0]
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_step_before_reset_and_after_close():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 4), np.float32))
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_assigned_state_must_be_the_envs(env):
    env.reset(seed=1)
    state = env.unwrapped.state
    for bad in (3, {"sim": state.sim}, state.replace(steps=state.steps[:2])):
        with pytest.raises(ValueError, match="state must be"):
            env.unwrapped.state = bad
    env.unwrapped.state = state.replace(steps=state.steps + 7)  # an edited state of the right form is taken
    np.testing.assert_array_equal(np.asarray(env.unwrapped.state.steps), np.asarray(state.steps) + 7)


def test_unknown_reset_option(env):
    with pytest.raises(ValueError, match="unknown reset option 'goal_minimum'"):
        env.reset(options={"goal_minimum": [0, 0, 0]})


@pytest.mark.parametrize(
    "options, match",
    [
        ({"goal_min": [2.0, 2.0, 2.0]}, "exceeds goal_max"),
        ({"goal_min": [0.0, 0.0]}, "must have shape"),
        ({"pos_max": [np.nan, 1.0, 1.0]}, "finite"),
        ({"reset_mask": np.ones(N + 1, bool)}, "reset_mask"),
    ],
)
def test_invalid_ranges(env, options, match):
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_reset_options_change_goals_and_persist(env):
    obs, _ = env.reset(seed=0, options={"goal_min": [0.5, 0.5, 1.0], "goal_max": [0.5, 0.5, 1.0]})
    goal = obs["pos"] + obs["difference_to_goal"]
    np.testing.assert_allclose(goal, np.tile([0.5, 0.5, 1.0], (N, 1)), atol=1e-5)
    env.reset()
    np.testing.assert_allclose(env.unwrapped.state.task["goal"], np.tile([0.5, 0.5, 1.0], (N, 1)), atol=1e-6)
    env.reset(options={"goal_min": [-1.0, -1.0, 0.5], "goal_max": [1.0, 1.0, 1.5]})


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_envs": 0}, "num_envs"),
        ({"freq": 7}, "freq"),
        ({"max_episode_time": -1.0}, "max_episode_time"),
        ({"autoreset_mode": "sometimes"}, "autoreset_mode"),
        ({"reward_weights": {"nope": 1.0}}, "unknown term 'nope'"),
        ({"randomize_params": {"colour": (0, 1)}}, "randomize_params"),
        ({"pos_min": [5.0, 5.0, 5.0]}, "exceeds pos_max"),
        ({"dynamics": "warp_drive"}, "dynamics"),
        ({"control": "telepathy"}, "control"),
        ({"drone": "cf3"}, "drone"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    num_envs = kwargs.pop("num_envs", 2)
    with pytest.raises(ValueError, match=match):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=num_envs, **kwargs)


def test_single_env_rejects_batch_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        gymnasium.make("DroneReachPos-v0", num_envs=3)


def test_step_kernel_reaches_the_sim():
    from crazyflow_envs.swarm import BatchedSwarmEnv

    vec = gymnasium.make_vec("DroneReachPos-v0", num_envs=2, step_kernel="xla")
    assert vec.unwrapped.sim.step_kernel == "xla"
    vec.close()
    with pytest.raises(ValueError, match="step_kernel must be one of"):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=2, step_kernel="triton")
    with pytest.raises(ValueError, match="step_kernel must be one of"):
        BatchedSwarmEnv(1, 2, step_kernel="cuda")
