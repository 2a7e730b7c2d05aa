"""Each RL library from the `clients` extra runs our envs on a tiny budget, through the code the docs show.

A library that is not installed skips its test (pip install -e '.[clients]').
"""

from __future__ import annotations

import json
import subprocess
import sys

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
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl", reason="torchrl is not installed (the clients extra)")
    # 3-step episodes in the batched envs: every env ends at steps 3 and 6
    rollouts = client_example("torchrl_envs").main(steps=6, max_episode_time=0.06)  # check_env_specs passed for each
    assert tuple(rollouts["single"].batch_size) == (6,)
    assert tuple(rollouts["vector"].batch_size) == (4, 6)
    assert rollouts["vector"]["next", "difference_to_goal"].shape == (4, 6, 3)
    assert rollouts["vector"]["next", "is_success"].dtype == torch.bool  # read by the registered info reader
    assert rollouts["vector"]["next", "crashed"].shape == (4, 6)
    assert tuple(rollouts["swarm"]["next", "drone", "observation"].shape[:2]) == (6, 4)
    same = rollouts["same_step"]
    ended = same["next", "done"].squeeze(-1)
    assert ended[:, [2, 5]].all() and ended.sum() == 8
    assert same["next", "reward_distance"].shape == (4, 6) and bool((same["next", "reward_distance"] > 0).all())
    # the ending step's next observation is the episode's last (final_obs), the following step starts from the reset
    obs = same["next", "observation"]
    continues = (obs[:, :-1] == same["observation"][:, 1:]).all(-1)
    assert continues[:, [0, 1, 3, 4]].all() and not continues[:, 2].any()
    assert bool(obs[:, 2].any(-1).all())  # not zeros, as a Dict observation's final step reads in torchrl 0.15


def test_torchrl_gym_env_with_num_envs_passes_check_env_specs():
    """`GymEnv(id, num_envs=n)` passes torchrl's spec check and carries every flat info key.

    (torchrl 0.15 builds an `AsyncVectorEnv` in Gymnasium's default NextStep mode, whose episode
    ends it reads as zeros: torchrl's behaviour, documented in docs/rl-libraries.md, "torchrl", and
    not asserted here.)
    """
    pytest.importorskip("torchrl", reason="torchrl is not installed (the clients extra)")
    # A fresh interpreter, as a user's script: GymEnv(num_envs=n) starts worker processes, which
    # must not be forked from a process where JAX runs (this one: pytest forked them and they
    # deadlocked). Imported first, torchrl sets the start method to spawn.
    code = """
import json
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

env = GymEnv("crazyflow_envs:DroneReachPos-v0", num_envs=2, max_episode_time=0.06)
check_env_specs(env, seed=0)
rollout = env.rollout(4, break_when_any_done=False)
env.close()
print(json.dumps({"third_step_done": bool(rollout["next", "done"].squeeze(-1)[:, 2].all()),
                  "rewards_read": bool((rollout["next", "reward_distance"][:, :2] > 0).all())}))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {"third_step_done": True, "rewards_read": True}


@pytest.mark.parametrize("backend", ["torch", "jax"])
def test_skrl_ppo_trains_in_both_backends(client_example, backend, tmp_path):
    pytest.importorskip("skrl", reason="skrl is not installed (the clients extra)")
    if backend == "jax":
        pytest.importorskip("flax", reason="skrl's JAX backend needs flax")
    agent = client_example("skrl_ppo").main(backend, timesteps=40, num_envs=4, directory=str(tmp_path))
    assert agent.__class__.__name__ == "PPO"
    assert list(tmp_path.glob("*/checkpoints/*")), list(tmp_path.rglob("*"))  # skrl's experiment folder


def test_tianshou_ppo_trains_end_to_end(client_example):
    pytest.importorskip("tianshou", reason="tianshou is not installed (the clients extra)")
    epochs = client_example("tianshou_ppo").main(max_epochs=2, epoch_num_steps=1024, num_envs=4, test_episodes=2)
    assert [e.epoch for e in epochs] == [1, 2]
    first, last = epochs[0].info_stat, epochs[-1].info_stat
    assert first.train_step >= 1024 and last.train_step >= 2048  # env steps collected for training
    assert 0 < first.update_step < last.update_step
    for e in epochs:
        losses = e.training_stat.get_loss_stats_dict()
        assert {"loss", "actor_loss", "vf_loss"} <= set(losses) and np.all(np.isfinite(list(losses.values())))
        assert e.training_stat.gradient_steps > 0
        test = e.test_collect_stat
        assert test.n_collected_episodes == 2 and np.all(np.isfinite(test.returns))
    assert np.isfinite(last.best_reward) and last.test_episode >= 4  # the initial test and one per epoch
