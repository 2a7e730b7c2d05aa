"""tianshou's vector env and collector around the single env (flat observations).

    python examples/clients/tianshou_collect.py

tianshou steps a list of single envs; use its in-process `DummyVectorEnv` (its subprocess vector
envs fork after JAX started, which deadlocks). The collector fills a replay buffer, as it does for
every tianshou algorithm; here with uniformly random actions.
"""

from __future__ import annotations

import gymnasium
from tianshou.algorithm.algorithm_base import RandomActionPolicy
from tianshou.data import Collector, CollectStats, VectorReplayBuffer
from tianshou.env import DummyVectorEnv

import crazyflow_envs  # noqa: F401 - registers the ids


def main(n_step: int = 2_000, num_envs: int = 4, seed: int = 0) -> tuple[CollectStats, VectorReplayBuffer]:
    """Collect `n_step` transitions from `num_envs` envs; return the collector's stats and buffer."""
    envs = DummyVectorEnv([lambda: gymnasium.make("DroneReachPos-v0", obs_mode="box") for _ in range(num_envs)])
    envs.seed(seed)
    policy = RandomActionPolicy(envs.action_space[0])
    buffer = VectorReplayBuffer(total_size=n_step, buffer_num=num_envs)
    stats = Collector(policy, envs, buffer).collect(n_step=n_step, reset_before_collect=True)
    envs.close()
    return stats, buffer


if __name__ == "__main__":
    stats, _ = main()
    print(stats)
