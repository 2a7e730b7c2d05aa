"""Each RL library from the `clients` extra runs our envs on a tiny budget, through the code the docs show.

A library that is not installed skips its test (pip install -e '.[clients]').
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.integration


def test_supersuit_concat_vec_envs_and_sb3_ppo_on_the_swarm(client_example):
    pytest.importorskip("supersuit", reason="SuperSuit is not installed (the clients extra)")
    model = client_example("sb3_supersuit").main(total_timesteps=128, n_drones=2, n_swarms=2)
    assert model.num_timesteps >= 128
    assert model.env.num_envs == 4  # 2 swarms x 2 drones, one SB3 entry per drone
    obs = model.env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4, 4) and np.all(np.isfinite(action))
    model.env.close()


def test_torchrl_gym_env_gym_wrapper_and_pettingzoo_wrapper(client_example):
    pytest.importorskip("torchrl", reason="torchrl is not installed (the clients extra)")
    rollouts = client_example("torchrl_envs").main(steps=6)  # check_env_specs passed for each env
    assert tuple(rollouts["single"].batch_size) == (6,)
    assert tuple(rollouts["vector"].batch_size) == (4, 6)
    assert rollouts["vector"]["next", "difference_to_goal"].shape == (4, 6, 3)
    assert tuple(rollouts["swarm"]["next", "drone", "observation"].shape[:2]) == (6, 4)


@pytest.mark.parametrize("backend", ["torch", "jax"])
def test_skrl_ppo_trains_in_both_backends(client_example, backend, tmp_path):
    pytest.importorskip("skrl", reason="skrl is not installed (the clients extra)")
    if backend == "jax":
        pytest.importorskip("flax", reason="skrl's JAX backend needs flax")
    agent = client_example("skrl_ppo").main(backend, timesteps=40, num_envs=4, directory=str(tmp_path))
    assert agent.__class__.__name__ == "PPO"
    assert list(tmp_path.glob("*/checkpoints/*")), list(tmp_path.rglob("*"))  # skrl's experiment folder


def test_tianshou_dummy_vector_env_collects_whole_episodes(client_example):
    pytest.importorskip("tianshou", reason="tianshou is not installed (the clients extra)")
    stats, buffer = client_example("tianshou_collect").main(n_step=400, num_envs=2)
    assert stats.n_collected_steps >= 400 and len(buffer) >= 400
    assert buffer.obs.shape[1:] == (16,) and np.all(np.isfinite(buffer.obs[: len(buffer)]))
