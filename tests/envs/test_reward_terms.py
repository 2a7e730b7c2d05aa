"""Reward terms, termination and success on hand-built states."""

from __future__ import annotations

import gymnasium
import jax.numpy as jnp
import numpy as np
import pytest

import crazyflow_envs  # noqa: F401
from crazyflow_envs.core import reward_terms_of


def _env(env_id, **kw):
    env = gymnasium.make_vec(env_id, num_envs=3, autoreset_mode="Disabled", **kw)
    env.reset(seed=0)
    return env.unwrapped


def _with_states(state, **fields):
    s = state.sim.states
    new = {k: jnp.asarray(np.asarray(v, np.float32)).reshape(getattr(s, k).shape) for k, v in fields.items()}
    return state.replace(sim=state.sim.replace(states=s.replace(**new)))


def test_reach_pos_terms_on_hand_built_state():
    env = _env("DroneReachPos-v0")
    goal = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1]], np.float32)
    state = env.state.replace(task={"goal": jnp.asarray(goal), "hold": jnp.zeros(3, jnp.int32)})
    pos = [[0, 0, 1], [0.05, 0, 1], [1.0, 0, 1]]
    vel = [[0, 0, 0], [0.1, 0, 0], [0, 0, 3.0]]
    state = _with_states(state, pos=pos, vel=vel)
    task = env.cfg.task
    action = jnp.zeros((3, 4))
    terms = task.reward_terms(state.sim, state.sim, state.task, action, action, jnp.zeros(3, bool))
    np.testing.assert_allclose(terms["distance"], np.exp(-2 * np.array([0, 0.05, 1.0])), rtol=1e-5)
    np.testing.assert_allclose(
        terms["precision"], np.exp(-((np.array([0, 0.05, 1.0]) / 0.1) ** 2)), rtol=1e-5, atol=1e-7
    )
    np.testing.assert_allclose(terms["speed"], [0, 0.1, 3.0], rtol=1e-5)
    np.testing.assert_allclose(terms["crash"], [0, 0, 0])
    # Hold counter and success: 25 steps (0.5 s at 50 Hz) inside the radius at low speed.
    ts = state.task
    for _ in range(25):
        ts = task.update(state.sim, ts, state.steps)
    np.testing.assert_array_equal(ts["hold"], [25, 25, 0])
    np.testing.assert_array_equal(task.success(state.sim, ts, state.steps, jnp.zeros(3, bool)), [True, True, False])


def test_action_rate_and_spin_terms():
    env = _env("DroneReachPos-v0")
    state = _with_states(env.state, ang_vel=[[0, 0, 0], [3, 4, 0], [0, 0, 1]])
    a = jnp.array([[0.0, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0]])
    prev = jnp.zeros((3, 4))
    terms = env.cfg.task.reward_terms(state.sim, state.sim, state.task, a, prev, jnp.zeros(3, bool))
    np.testing.assert_allclose(terms["action_rate"], [0, 1, 0.5], rtol=1e-6)
    np.testing.assert_allclose(terms["spin"], [0, 5, 1], rtol=1e-6)


def test_crash_rules():
    env = _env("DroneReachPos-v0")
    task = env.cfg.task
    q_flip = [0, 1, 0, 0]  # 180 deg about x: upside down
    state = _with_states(
        env.state,
        pos=[[0, 0, 1], [5, 0, 1], [0, 0, 1]],
        quat=[[0, 0, 0, 1], [0, 0, 0, 1], q_flip],
    )
    np.testing.assert_array_equal(task.crashed(state.sim, state.sim, state.task), [False, True, True])
    on_floor = _with_states(env.state, pos=[[0, 0, -0.001], [0, 0, 0.5], [0, 0, 1]])
    np.testing.assert_array_equal(task.crashed(on_floor.sim, on_floor.sim, on_floor.task), [True, False, False])
    nan = _with_states(env.state, pos=[[np.nan, 0, 1], [0, 0, 0.5], [0, 0, 1]])
    np.testing.assert_array_equal(task.crashed(nan.sim, nan.sim, nan.task), [True, False, False])


def test_landing_success_needs_pad_and_gentle_touchdown():
    env = _env("DroneLanding-v0")
    task = env.cfg.task
    pad = jnp.zeros((3, 3))
    ts = task.init_state(3) | {"pad": pad, "last_vz": jnp.array([-0.2, -0.2, -0.9])}
    state = _with_states(env.state, pos=[[0.05, 0, -0.001], [0.5, 0, -0.001], [0, 0, -0.001]])
    ts = task.update(state.sim, ts, jnp.array([10, 10, 10]))
    np.testing.assert_array_equal(ts["touchdown"], [True, True, True])
    np.testing.assert_array_equal(task.success(state.sim, ts, state.steps, ts["touchdown"]), [True, False, False])
    terms = task.reward_terms(state.sim, state.sim, ts, jnp.zeros((3, 4)), jnp.zeros((3, 4)), jnp.zeros(3, bool))
    remaining = task.max_episode_steps - 10 + 1
    np.testing.assert_allclose(terms["landed"], [remaining, 0, 0])


def test_figure_eight_success_on_mean_error():
    env = _env("DroneFigureEightTrajectory-v0")
    task = env.cfg.task
    steps = jnp.full(3, task.max_episode_steps)
    ts = {"error_sum": jnp.array([0.1, 0.2, 0.1]) * task.max_episode_steps}
    done = jnp.array([True, True, False])
    np.testing.assert_array_equal(task.success(env.state.sim, ts, steps, done), [True, False, False])


@pytest.mark.parametrize(
    "env_id", ["DroneReachPos-v0", "DroneReachVel-v0", "DroneLanding-v0", "DroneFigureEightTrajectory-v0"]
)
def test_reward_is_weighted_sum_of_terms(env_id):
    env = gymnasium.make_vec(env_id, num_envs=3, reward_weights={"crash": -3.0})
    env.reset(seed=0)
    weights = dict(env.unwrapped.cfg.weights)
    assert weights["crash"] == -3.0
    for _ in range(3):
        _, reward, _, _, info = env.step(env.action_space.sample())
    expected = sum(weights[k] * v for k, v in reward_terms_of(info).items())
    np.testing.assert_allclose(reward, expected, rtol=1e-5, atol=1e-6)


def test_diverged_world_is_flagged_terminated_and_reset_without_leaking():
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=3)
    env.reset(seed=0)
    u = env.unwrapped
    s = u.state.sim.states
    bad = u.state.replace(sim=u.state.sim.replace(states=s.replace(vel=s.vel.at[1].set(jnp.nan))))
    u.state = bad
    obs, reward, term, trunc, info = env.step(np.zeros((3, 4), np.float32))
    np.testing.assert_array_equal(info["diverged"], [False, True, False])
    assert term[1] and np.all(np.isfinite(reward))
    for v in obs.values():
        assert np.all(np.isfinite(v))
