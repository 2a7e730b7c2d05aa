"""The gymnax-style functional envs (crazyflow_envs.functional): jit, vmap, determinism, parity, errors.

Compiling an env step costs seconds on a CPU, so the sweep over every id only traces (`jax.eval_shape`:
what `jit` and `vmap` need of a function) and the runs share a few programs.
"""

from __future__ import annotations

import functools
import importlib.util
import re
import sys
from pathlib import Path
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import crazyflow_envs
from crazyflow_envs import functional
from crazyflow_envs.swarm import BatchedSwarmEnv
from sim.state import seed_key

CONFIGS = [
    *((env_id, {}) for env_id in crazyflow_envs.ENV_IDS),
    ("DroneReachPos-v0", {"control": "body_rate", "dynamics": "first_principles"}),
    (functional.SWARM_ID, {"n_drones": 3}),
]
SHORT = {"max_episode_time": 0.5}  # 25 steps: episodes end inside short rollouts
N_ENVS, N_STEPS = 3, 40


def _rollout(
    env: functional.FunctionalEnv, params: functional.EnvParams, reset_keys: jax.Array, step_keys: jax.Array,
    actions: jax.Array, carried: jax.Array | None = None,
) -> tuple:  # fmt: skip
    """A batch of envs, one per reset key, stepped with `step_keys` (T, B) and `actions` (T, B, ...).

    Envs flagged in `carried` (B,) step with the key their state carries instead: the random stream
    a Gymnasium env seeded with the reset key would use. Returns (first obs, (obs, reward, done,
    is_success) per step). One compiled program for every call of the same shapes.
    """
    carried = jnp.zeros(reset_keys.shape, bool) if carried is None else carried
    return _run(env)(params, reset_keys, step_keys, actions, carried)


@functools.cache
def _run(env: functional.FunctionalEnv):
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def run(
        params: functional.EnvParams,
        reset_keys: jax.Array,
        step_keys: jax.Array,
        actions: jax.Array,
        carried: jax.Array,
    ) -> tuple:
        obs, state = v_reset(reset_keys, params)

        def one(state: Any, xs: tuple) -> tuple:  # noqa: ANN401
            key, a = xs
            own = jax.random.key_data(state.sim.core.rng_key)
            data = jnp.where(carried[:, None], own, jax.random.key_data(key))
            obs, state, reward, done, info = v_step(jax.random.wrap_key_data(data), state, a, params)
            return state, (obs, reward, done, info["is_success"])

        return obs, jax.lax.scan(one, state, (step_keys, actions))[1]

    return jax.jit(run)


def _keys(seed: int, shape: tuple[int, ...] = (N_ENVS,)) -> jax.Array:
    return jax.random.split(jax.random.key(seed), shape)


@pytest.fixture(scope="module")
def reach_pos():
    return functional.make("DroneReachPos-v0", **SHORT)


def _actions(seed: int, shape: tuple[int, ...]) -> jax.Array:
    return jnp.asarray(np.random.default_rng(seed).uniform(-0.5, 0.5, shape), jnp.float32)


@pytest.mark.parametrize(("env_id", "kwargs"), CONFIGS, ids=lambda c: str(c))
def test_every_id_traces_under_jit_and_vmap_with_the_spaces_shapes(env_id, kwargs):
    env, params = functional.make(env_id, **kwargs)
    obs_space, act_space = env.observation_space(params), env.action_space(params)
    assert obs_space is env.observation_space() and obs_space.dtype == np.float32
    keys = jax.random.split(jax.random.key(0), N_ENVS)
    obs, state = jax.eval_shape(jax.vmap(env.reset, in_axes=(0, None)), keys, params)
    assert (obs.shape, obs.dtype) == ((N_ENVS, *obs_space.shape), jnp.float32)
    actions = jax.ShapeDtypeStruct((N_ENVS, *act_space.shape), jnp.float32)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    obs, state, reward, done, info = jax.eval_shape(step, keys, state, actions, params)
    assert obs.shape == (N_ENVS, *obs_space.shape)
    per_agent = act_space.shape[:-1]  # (n_drones,) for the swarm, () for one drone
    assert reward.shape == (N_ENVS, *per_agent) and reward.dtype == jnp.float32
    assert (done.shape, done.dtype) == ((N_ENVS,), jnp.bool_)
    assert info["final_obs"].shape == obs.shape
    assert info["terminated"].shape == info["truncated"].shape == (N_ENVS, *per_agent)


def test_same_keys_same_rollout_and_other_keys_differ(reach_pos):
    env, params = reach_pos
    keys, step_keys, actions = _keys(1), _keys(2, (N_STEPS, N_ENVS)), _actions(0, (N_STEPS, N_ENVS, 4))
    first, second = _rollout(env, params, keys, step_keys, actions), _rollout(env, params, keys, step_keys, actions)
    jax.tree.map(np.testing.assert_array_equal, first, second)
    other = _rollout(env, params, _keys(3), step_keys, actions)
    assert not np.allclose(first[0], other[0])
    obs, (step_obs, reward, done, _) = first
    assert np.all(np.isfinite(step_obs)) and np.all(np.isfinite(reward))
    assert np.all(done.sum(axis=0) >= 1)  # every env finished an episode and was reset inside the rollout
    assert env.observation_space(params).contains(np.asarray(obs[0]))


def test_the_step_key_draws_the_next_episode(reach_pos):
    """Other step keys change nothing until an episode ends, then the new episode's start differs."""
    env, params = reach_pos
    keys, actions = _keys(1), _actions(0, (N_STEPS, N_ENVS, 4))
    _, (obs, _, done, _) = _rollout(env, params, keys, _keys(2, (N_STEPS, N_ENVS)), actions)
    _, (other, _, other_done, _) = _rollout(env, params, keys, _keys(4, (N_STEPS, N_ENVS)), actions)
    assert np.all(np.any(done, axis=0))
    first_end = np.argmax(np.asarray(done), axis=0)
    for i, t in enumerate(first_end):
        np.testing.assert_array_equal(obs[:t, i], other[:t, i])
        np.testing.assert_array_equal(done[: t + 1, i], other_done[: t + 1, i])
        assert not np.allclose(obs[t, i], other[t, i])  # the reset observation of the next episode


def test_a_vmapped_batch_is_independent_envs(reach_pos):
    """Env i of a batch depends on its own keys and actions only: reversing the batch reverses the outputs."""
    env, params = reach_pos
    keys, step_keys, actions = _keys(5), _keys(6, (N_STEPS, N_ENVS)), _actions(1, (N_STEPS, N_ENVS, 4))
    obs, steps = _rollout(env, params, keys, step_keys, actions)
    obs_b, steps_b = _rollout(env, params, keys[::-1], step_keys[:, ::-1], actions[:, ::-1])
    np.testing.assert_array_equal(obs, obs_b[::-1])
    for a, b in zip(steps, steps_b, strict=True):
        np.testing.assert_array_equal(a, b[:, ::-1])


def test_matches_the_gymnasium_vector_env_of_one_world_for_the_same_seed(reach_pos):
    """Same observations, rewards and ends as `make_vec(num_envs=1, autoreset_mode="SameStep")`.

    The vector env draws from one random stream carried in its state, started by the seed; the
    functional env draws from the key given to each call. Giving `reset` the seed's key and each
    `step` the key the state carries makes the streams one (env 0 of the rollout below). Batches
    cannot match this way: a vector env of n worlds draws all starts from one key, a vmapped batch
    each from its own key (the batch test above checks what that gives instead).
    """
    env, params = reach_pos
    vec = gymnasium.make_vec(
        "DroneReachPos-v0", num_envs=1, vectorization_mode="vector_entry_point", autoreset_mode="SameStep",
        obs_mode="box", **SHORT,
    )  # fmt: skip
    seed = 11
    actions = _actions(2, (N_STEPS, N_ENVS, 4))
    keys = jnp.concatenate([seed_key(seed)[None], _keys(7, (N_ENVS - 1,))])
    carried = jnp.arange(N_ENVS) == 0
    first, (obs, reward, done, success) = _rollout(env, params, keys, _keys(8, (N_STEPS, N_ENVS)), actions, carried)
    vec_obs, _ = vec.reset(seed=seed)
    np.testing.assert_allclose(vec_obs[0], first[0], rtol=1e-5, atol=1e-5)
    for t, a in enumerate(np.asarray(actions[:, :1])):
        vec_obs, vec_reward, terminated, truncated, info = vec.step(a)
        np.testing.assert_allclose(vec_obs[0], obs[t, 0], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(vec_reward[0], reward[t, 0], rtol=1e-5, atol=1e-6)
        assert bool(done[t, 0]) == bool(terminated[0] or truncated[0])
        if done[t, 0]:
            assert bool(success[t, 0]) == bool(info["final_info"]["is_success"][0])
    assert np.any(done[:, 0])  # the comparison crossed an autoreset
    vec.close()


def test_params_change_episodes_without_recompiling(reach_pos):
    env, params = reach_pos
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.key(4), N_ENVS)
    reset(keys, params)
    goal = jnp.asarray([0.5, -0.25, 1.25], params.options["goal_min"].dtype)
    fixed = params.replace(options=params.options | {"goal_min": goal, "goal_max": goal})
    obs, _ = reset(keys, fixed)
    s = env.obs_slices
    np.testing.assert_allclose(
        obs[:, s["pos"]] + obs[:, s["difference_to_goal"]], np.tile(goal, (N_ENVS, 1)), atol=1e-6
    )
    assert reset._cache_size() == 1


def test_raw_prng_keys_are_the_typed_keys_of_the_same_seed(reach_pos):
    env, params = reach_pos
    raw = jax.eval_shape(env.reset, jax.random.PRNGKey(5), params)[1].sim.core.rng_key
    assert raw.dtype == jax.random.key(5).dtype
    key = functional._as_key(jax.random.PRNGKey(5))
    np.testing.assert_array_equal(jax.random.key_data(key), jax.random.key_data(jax.random.key(5)))


@pytest.mark.slow
def test_swarm_matches_the_batched_swarm_of_one_world():
    env, params = functional.make(functional.SWARM_ID, n_drones=3)
    batched = BatchedSwarmEnv(num_worlds=1, n_drones=3, step_kernel="xla")
    seed = 2
    vec_obs, _ = batched.reset(seed=seed)
    obs, state = env.reset(seed_key(seed), params)
    np.testing.assert_allclose(vec_obs[0], obs, rtol=1e-5, atol=1e-5)
    step = jax.jit(env.step)
    for a in np.asarray(_actions(3, (5, 1, 3, 4))):
        vec_obs, vec_reward, *_ = batched.step(a)
        obs, state, reward, done, info = step(state.sim.core.rng_key, state, a[0], params)
        np.testing.assert_allclose(vec_obs[0], obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(vec_reward[0], reward, rtol=1e-5, atol=1e-6)
        assert obs.shape == env.observation_space().shape and info["alive"].shape == (3,)
    batched.close()


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"env_id": "DroneHover-v0"}, ValueError, "unknown env id 'DroneHover-v0'"),
        ({"num_envs": 4}, ValueError, "num_envs cannot be set for a functional env: vmap"),
        ({"autoreset_mode": "NextStep"}, ValueError, "autoreset_mode cannot be set"),
        ({"render_mode": "human"}, ValueError, "render_mode cannot be set"),
        ({"goal_radius": 1.0}, TypeError, "unexpected keyword argument 'goal_radius'"),
        ({"obs_mode": "flat"}, ValueError, "obs_mode must be one of"),
    ],
)
def test_make_refuses_bad_arguments(kwargs, error, match):
    kwargs = {"env_id": "DroneReachPos-v0"} | kwargs
    with pytest.raises(error, match=match):
        functional.make(**kwargs)


def test_reset_and_step_refuse_bad_arguments(reach_pos):
    env, params = reach_pos
    with pytest.raises(ValueError, match="key must be a JAX PRNG key"):
        env.reset(0, params)
    with pytest.raises(ValueError, match=r"key must be one key \(vmap over a batch of keys\)"):
        env.reset(jax.random.split(jax.random.key(0), 2), params)
    with pytest.raises(TypeError, match="params must be the EnvParams"):
        env.reset(jax.random.key(0), {"goal_min": 0.0})
    _, state = jax.eval_shape(env.reset, jax.random.key(0), params)
    with pytest.raises(ValueError, match=r"action must have shape \(4,\) \(one env; vmap step for a batch\)"):
        jax.eval_shape(env.step, jax.random.key(0), state, jnp.zeros((2, 4)), params)
    with pytest.raises(ValueError, match="action must be a numeric array"):
        jax.eval_shape(env.step, jax.random.key(0), state, jnp.zeros(4, bool), params)
    with pytest.raises(TypeError, match="state must be the EnvState"):
        env.step(jax.random.key(0), {"pos": jnp.zeros(3)}, jnp.zeros(4), params)


def _docs_block(page: str) -> str:
    """The first Python code block of a docs page."""
    text = (Path(__file__).resolve().parents[2] / "docs" / page).read_text()
    return re.search(r"```python\n(.*?)```", text, re.DOTALL).group(1)


@pytest.mark.integration
def test_docs_snippet_runs(capsys):
    namespace: dict = {}
    exec(compile(_docs_block("jax-functional.md"), "docs/jax-functional.md", "exec"), namespace)  # noqa: S102
    assert namespace["obs"].shape == (16, 16) and namespace["reward"].shape == (16,)
    assert "'is_success'" in capsys.readouterr().out


@pytest.mark.slow
def test_example_trains_briefly_and_prints_the_summary(capsys, monkeypatch):
    path = Path(__file__).resolve().parents[2] / "examples" / "purejaxrl_ppo.py"
    spec = importlib.util.spec_from_file_location("purejaxrl_ppo", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "purejaxrl_ppo", module)  # flax's dataclasses look the module up
    spec.loader.exec_module(module)
    assert module.parse_args(["--total-steps", "512", "--seed", "3"]).total_steps == 512
    tiny = {"num_envs": 8, "num_steps": 16, "update_epochs": 2, "num_minibatches": 2, "eval_envs": 4, "print_every": 1}
    summary = module.main(total_steps=512, seed=3, **tiny)
    out = capsys.readouterr().out
    progress = [line for line in out.splitlines() if line.startswith("steps")]
    assert len(progress) == 4  # a line per update: 512 / (8 * 16)
    assert "success rate" in out and "mean return" in out
    assert summary["steps"] == 512 and 0.0 <= summary["success_rate"] <= 1.0
    assert np.isfinite(summary["mean_return"])
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        module.main(total_steps=512, seed=-1, **tiny)
    with pytest.raises(ValueError, match="total_steps must be >= num_envs \\* num_steps = 128"):
        module.make_train(module.CONFIG | tiny | {"total_steps": 64})
