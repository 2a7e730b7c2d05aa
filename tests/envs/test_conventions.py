"""The conventions RL libraries rely on: Gymnasium vector info, keywords, seeds, pickling, PettingZoo."""

from __future__ import annotations

import dataclasses
import os

import cloudpickle
import gymnasium
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import crazyflow_envs  # noqa: F401
from crazyflow_envs.base import DroneVecEnv
from crazyflow_envs.core import EnvConfig, check_reward_terms
from crazyflow_envs.swarm import BatchedSwarmEnv, parallel_env
from crazyflow_envs.swarm.core import SwarmConfig
from crazyflow_envs.tasks.reach_pos import ReachPosTask

N = 3
ZERO = np.zeros((N, 4), np.float32)


def _assert_masked(info: dict, mask: np.ndarray, where: str = "info") -> None:
    """Every key at every level has a `_key` bool mask equal to `mask` (final_* are checked by the caller)."""
    for key, value in info.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        assert f"_{key}" in info, f"{where}[{key!r}] has no mask"
        got = np.asarray(info[f"_{key}"])
        assert got.dtype == bool and got.shape == (N,), (where, key)
        np.testing.assert_array_equal(got, mask, err_msg=f"{where}['_{key}']")
        if isinstance(value, dict):
            _assert_masked(value, mask, f"{where}[{key!r}]")


def _reference(mode: str) -> gymnasium.vector.SyncVectorEnv:
    return gymnasium.make_vec("DroneReachPos-v0", num_envs=N, vectorization_mode="sync", max_episode_time=0.06,
                              vector_kwargs={"autoreset_mode": mode})  # fmt: skip


def _native(mode: str, **kwargs) -> gymnasium.vector.VectorEnv:
    return gymnasium.make_vec("DroneReachPos-v0", num_envs=N, max_episode_time=0.06, autoreset_mode=mode, **kwargs)


def _dtypes(info: dict) -> dict:
    """The dtype of every array of `info`, nested dicts included (`final_obs`, one object per env, left out)."""
    return {k: _dtypes(v) if isinstance(v, dict) else np.asarray(v).dtype for k, v in info.items() if k != "final_obs"}


def _key_tree(info: dict) -> dict:
    return {k: _key_tree(v) if isinstance(v, dict) else None for k, v in info.items() if k != "final_obs"}


@pytest.mark.parametrize("mode", ["NextStep", "SameStep", "Disabled"])
def test_native_info_has_sync_vector_env_masks_at_every_level(mode):
    """Same keys and masks as Gymnasium's own SyncVectorEnv over the single env, step by step."""
    native, ref = _native(mode), _reference(mode)
    native.reset(seed=0)
    ref.reset(seed=0)
    steps = 3 if mode == "Disabled" else 5  # episodes end after 3 steps
    for _ in range(steps):
        out, want = native.step(ZERO), ref.step(ZERO)
        info, ref_info = out[4], want[4]
        # SyncVectorEnv leaves out a key no env reports; ours keeps it with an all-False mask.
        present = np.asarray(ref_info.get("_is_success", np.zeros(N, bool)))
        step_keys = {k: v for k, v in _key_tree(info).items() if not k.startswith(("final", "_final"))}
        if present.any():
            assert step_keys == {k: v for k, v in _key_tree(ref_info).items() if not k.startswith(("final", "_final"))}
            # Flags are bool arrays in both (SyncVectorEnv batches a NumPy bool scalar into an object array).
            assert {k: v for k, v in _dtypes(info).items() if k in step_keys} == {
                k: v for k, v in _dtypes(ref_info).items() if k in step_keys
            }
        ended = out[2] | out[3]
        # As SyncVectorEnv: `final_obs` and `final_info` exactly in SAME_STEP steps where an env ended.
        assert {k for k in info if k.startswith(("final", "_final"))} == {
            k for k in ref_info if k.startswith(("final", "_final"))
        }
        if "final_info" in ref_info:
            assert _key_tree(info["final_info"]) == _key_tree(ref_info["final_info"])
            assert _dtypes(info["final_info"]) == _dtypes(ref_info["final_info"])
        _assert_masked({k: v for k, v in info.items() if not k.startswith("final")}, present)
        if mode == "SameStep" and ended.any():
            np.testing.assert_array_equal(info["_final_obs"], ended)
            np.testing.assert_array_equal(info["_final_info"], ended)
            _assert_masked(info["final_info"], ended, "final_info")
            assert info["final_obs"].dtype == object and info["final_obs"].shape == (N,)
            for i in range(N):
                if ended[i]:
                    assert native.single_observation_space.contains(info["final_obs"][i])
                    assert set(info["final_obs"][i]) == set(ref_info["final_obs"][i])
                else:
                    assert info["final_obs"][i] is None
    native.close()
    ref.close()


def test_masks_do_not_make_reward_terms_or_single_env_info_wrong():
    env = _native("NextStep")
    env.reset(seed=0)
    info = env.step(ZERO)[4]
    with pytest.raises(ValueError, match="read-only"):
        info["_is_success"][0] = False  # one mask serves every key of a level: it cannot be changed by mistake
    single = gymnasium.make("DroneReachPos-v0")
    single.reset(seed=0)
    sinfo = single.step(np.zeros(4, np.float32))[4]
    assert not [k for k in sinfo if k.startswith("_")] and "reward_distance" in sinfo


def test_reward_terms_are_flat_keys_beside_the_declared_info_keys():
    env = _native("SameStep")
    env.reset(seed=0)
    for _ in range(3):  # 3-step episodes: every env ends at the third step
        info = env.step(ZERO)[4]
    terms = {f"reward_{k}" for k, _ in env.unwrapped.cfg.weights}
    assert "reward_distance" in terms
    assert {k for k in info if not k.startswith("_")} == set(EnvConfig.info_keys) | terms
    assert {k for k in info["final_info"] if not k.startswith("_")} == set(EnvConfig.info_keys) - {
        "final_obs",
        "final_info",
    } | terms
    batch = BatchedSwarmEnv(1, 2)
    batch.reset(seed=0)
    sinfo = batch.step(np.zeros((1, 2, 4)))[4]
    assert set(sinfo) == set(SwarmConfig.info_keys) | {f"reward_{k}" for k, _ in batch.cfg.weights}


def test_reward_term_names_are_checked_at_construction():
    task = ReachPosTask()
    with pytest.raises(ValueError, match="non-empty strings"):
        DroneVecEnv(dataclasses.replace(task, weights=(*task.weights, ("", 1.0))))
    with pytest.raises(ValueError, match="info key 'reward_x' is already an info key"):
        check_reward_terms(["distance", "x"], ("is_success", "reward_x"))


def test_unknown_keyword_is_a_type_error_and_bad_values_stay_value_errors():
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=2, frameskip=4)
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        gymnasium.make("DroneReachPos-v0", frameskip=4)
    with pytest.raises(ValueError, match="freq"):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=2, freq=7)
    with pytest.raises(ValueError, match="obs_mode"):
        gymnasium.make_vec("DroneReachPos-v0", num_envs=2, obs_mode="image")


def test_autoreset_mode_and_sub_env_access():
    env = _native("SameStep")
    assert env.autoreset_mode == AutoresetMode.SAME_STEP == env.metadata["autoreset_mode"]
    assert env.get_attr("freq") == (50,) * N
    assert env.call("render") == (None,) * N  # a method: called, its result per env
    env.set_attr("render_mode", "rgb_array")
    assert env.get_attr("render_mode") == ("rgb_array",) * N
    env.set_attr("render_mode", [None] * N)
    assert env.render_mode is None
    with pytest.raises(ValueError, match="one entry per env"):
        env.set_attr("render_mode", [None])
    with pytest.raises(ValueError, match="share one value"):
        env.set_attr("render_mode", [None, "rgb_array", None])
    with pytest.raises(AttributeError):
        env.get_attr("no_such_attribute")


def _next_obs(env, action):
    out = env.step(action)
    return out[0] if not isinstance(env, type(parallel_env)) else out


@pytest.mark.parametrize("kind", ["make", "make_vec", "make_vec_same_step", "swarm"])
def test_cloudpickle_copy_steps_like_the_original(kind):
    if kind == "make":
        env, action = gymnasium.make("DroneReachPos-v0"), np.full(4, 0.2, np.float32)
    elif kind == "swarm":
        env = parallel_env(n_drones=2)
        action = {a: np.full(4, 0.2, np.float32) for a in env.possible_agents}
    else:
        mode = "SameStep" if kind.endswith("same_step") else "NextStep"
        env, action = _native(mode, obs_mode="dict"), np.full((N, 4), 0.2, np.float32)
    env.reset(seed=7)
    env.step(action)
    copy = cloudpickle.loads(cloudpickle.dumps(env))
    for _ in range(4):  # across an episode end (3 steps) for the vector envs
        jax.tree.map(np.testing.assert_array_equal, env.step(action)[0], copy.step(action)[0])
    jax.tree.map(np.testing.assert_array_equal, env.reset(seed=3)[0], copy.reset(seed=3)[0])
    jax.tree.map(np.testing.assert_array_equal, env.step(action)[0], copy.step(action)[0])
    copy.close()
    env.close()


def _first_obs(env, seed):
    obs = env.reset(seed=seed)[0]
    return np.concatenate([np.ravel(v) for _, v in sorted(obs.items())])


@pytest.mark.parametrize("kind", ["make", "make_vec", "swarm"])
def test_large_seeds_are_valid_and_distinct_and_negative_ones_refused(kind):
    env = {"make": lambda: gymnasium.make("DroneReachPos-v0"), "make_vec": lambda: _native("NextStep"),
           "swarm": lambda: parallel_env(n_drones=2)}[kind]()  # fmt: skip
    big = 2**63
    a, b = _first_obs(env, big), _first_obs(env, big)
    np.testing.assert_array_equal(a, b)
    # jax.random.key keeps 32 bits: 2**63 and 2**64 + 2**63 would collide with 0 without folding.
    others = [_first_obs(env, s) for s in (0, big + 1, 2**64 + big, 2**100)]
    for other in others:
        assert not np.array_equal(a, other)
    before = _first_obs(env, 5)
    with pytest.raises(ValueError, match="non-negative"):
        env.reset(seed=-1)
    # A failed reset changed nothing: the env steps on as if it had not been called.
    np.testing.assert_array_equal(_first_obs(env, 5), before)
    env.close()


def test_failed_reset_changes_nothing():
    env, twin = _native("NextStep"), _native("NextStep")
    env.reset(seed=1)
    twin.reset(seed=1)
    with pytest.raises(ValueError):
        env.reset(seed=-3, options={"goal_min": [0.0, 0.0, 0.9]})
    with pytest.raises(ValueError):
        env.reset(options={"goal_min": [0.0, 0.0, 0.9], "reset_mask": np.ones(N + 1, bool)})
    jax.tree.map(np.testing.assert_array_equal, env.step(ZERO)[0], twin.step(ZERO)[0])
    jax.tree.map(np.testing.assert_array_equal, env.reset()[0], twin.reset()[0])  # same ranges, same stream


def test_swarm_bad_reset_options_change_nothing():
    env, twin = parallel_env(n_drones=2), parallel_env(n_drones=2)
    env.reset(seed=4, options={"formation": "line"})
    twin.reset(seed=4, options={"formation": "line"})
    with pytest.raises(ValueError, match="spacing"):
        env.reset(options={"formation": "circle", "spacing": -1.0})
    assert env.agents == twin.agents
    zero = {a: np.zeros(4, np.float32) for a in env.possible_agents}
    jax.tree.map(np.testing.assert_array_equal, env.step(zero)[0], twin.step(zero)[0])
    jax.tree.map(np.testing.assert_array_equal, env.reset()[0], twin.reset()[0])  # still "line"


def test_swarm_max_cycles_and_stepping_after_every_agent_is_done():
    from pettingzoo.test import parallel_api_test

    env = parallel_env(n_drones=2, max_cycles=4)
    env.reset(seed=0)
    zero = {a: np.zeros(4, np.float32) for a in env.possible_agents}
    for i in range(4):
        assert env.agents, f"episode ended early at step {i}"
        _, _, term, trunc, _ = env.step({a: zero[a] for a in env.agents})
    assert not env.agents and all(term[a] or trunc[a] for a in term)
    assert env.step({}) == ({}, {}, {}, {}, {})  # PettingZoo: nothing left to step, no error
    assert env.step(zero) == ({}, {}, {}, {}, {})  # actions of agents that left are ignored
    with pytest.raises(ValueError, match="max_cycles"):
        parallel_env(n_drones=2, max_cycles=0)
    with pytest.raises(ValueError, match="not both"):
        parallel_env(n_drones=2, max_cycles=4, max_episode_time=1.0)
    parallel_api_test(parallel_env(n_drones=2, max_cycles=6), num_cycles=10)


def test_swarm_black_death_style_stepping_after_all_crashed():
    """SuperSuit's black_death_v3 keeps stepping with the live agents' actions once all have crashed."""
    env = parallel_env(n_drones=2, max_episode_time=2.0)
    env.reset(seed=0)
    fall = {a: np.array([0, 0, 0, -1.0], np.float32) for a in env.possible_agents}  # no thrust: both crash
    for _ in range(100):
        env.step({a: fall[a] for a in env.agents})
        if not env.agents:
            break
    assert not env.agents
    for _ in range(3):
        assert env.step({a: fall[a] for a in env.agents}) == ({}, {}, {}, {}, {})


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@pytest.mark.parametrize("make", [lambda: gymnasium.make("DroneReachPos-v0", render_mode="human"),
                                  lambda: parallel_env(n_drones=2, render_mode="human")])  # fmt: skip
def test_human_render_mode_is_accepted(make):
    env = make()  # construction never needs a display
    assert env.render_mode == "human" and "human" in env.metadata["render_modes"]
    if not _has_display():
        pytest.skip("no display: a human render window cannot open here")
    env.reset(seed=0)
    env.close()


def test_box_observations_layout_and_checker():
    box = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, obs_mode="box")
    ref = gymnasium.make_vec("DroneReachPos-v0", num_envs=N)
    assert isinstance(box.single_observation_space, gymnasium.spaces.Box)
    assert box.single_observation_space == gymnasium.spaces.flatten_space(ref.single_observation_space)
    flat, obs = box.reset(seed=2)[0], ref.reset(seed=2)[0]
    slices = box.unwrapped.obs_slices
    assert list(slices) == list(obs) and max(s.stop for s in slices.values()) == flat.shape[1]
    for name, sl in slices.items():
        np.testing.assert_array_equal(flat[:, sl], obs[name].reshape(N, -1))
    for _ in range(3):
        flat, obs = box.step(ZERO)[0], ref.step(ZERO)[0]
    for i in range(N):  # each row is Gymnasium's flatten of that env's Dict observation
        single = {k: v[i] for k, v in obs.items()}
        np.testing.assert_array_equal(flat[i], gymnasium.spaces.flatten(ref.single_observation_space, single))


@pytest.mark.parametrize("vectorization_mode", ["vector_entry_point", "sync"])
def test_box_observations_in_both_vectorization_modes(vectorization_mode):
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=N, vectorization_mode=vectorization_mode, obs_mode="box")
    obs, _ = env.reset(seed=0)
    assert env.single_observation_space.shape == (16,) and env.observation_space.contains(obs)
    for _ in range(4):
        obs = env.step(ZERO)[0]
        assert env.observation_space.contains(obs)
    env.close()


@pytest.mark.parametrize("env_id", list(crazyflow_envs.ENV_IDS))
def test_box_observations_pass_check_env(env_id):
    import warnings

    env = gymnasium.make(env_id, obs_mode="box").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    assert set(env.vec.obs_slices) == set(gymnasium.make_vec(env_id, num_envs=1).single_observation_space.spaces)


@pytest.mark.parametrize("env_id", list(crazyflow_envs.ENV_IDS))
def test_env_card_states_the_box_layout(env_id):
    import re

    env = gymnasium.make_vec(env_id, num_envs=1, obs_mode="box").unwrapped
    card = " ".join(type(env).__doc__.split())
    stated = card[card.index('obs_mode="box"') : card.index("Reward terms")]
    layout = {name: slice(int(a), int(b)) for name, a, b in re.findall(r"(\w+) (\d+):(\d+)", stated)}
    assert layout == env.obs_slices
    env.close()


def _wrapped_chain(vectorization_mode: str) -> gymnasium.vector.VectorEnv:
    """The chain docs/rl-libraries.md shows (examples/clients/gymnasium_wrappers.py)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "clients" / "gymnasium_wrappers.py"
    spec = importlib.util.spec_from_file_location("gymnasium_wrappers_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_env(N, vectorization_mode, max_episode_time=0.06)


@pytest.mark.parametrize("vectorization_mode", ["vector_entry_point", "sync"])
def test_gymnasium_vector_wrapper_chain_keeps_every_mask(vectorization_mode):
    env = _wrapped_chain(vectorization_mode)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) or obs.shape == env.observation_space.shape
    ended = np.zeros(N, bool)
    for _ in range(5):  # two episode ends (3 steps each, then the NextStep reset)
        was_done = ended
        obs, reward, term, trunc, info = env.step(np.zeros((N, 4), np.float32))
        assert obs.shape == (N, 16) and np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
        ended = term | trunc
        step_info = {k: v for k, v in info.items() if k not in ("episode", "_episode")}
        if step_info or not was_done.all():  # SyncVectorEnv leaves out keys no env reports
            _assert_masked(step_info, ~was_done)
        # RecordEpisodeStatistics' own entry: masked by the envs that ended (its r/l/t carry no masks).
        np.testing.assert_array_equal(info.get("_episode", np.zeros(N, bool)), ended)
        if ended.any():
            assert np.all(info["episode"]["l"][ended] == 3)
    env.close()
