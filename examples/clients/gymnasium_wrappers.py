"""Gymnasium's vector wrappers on the batched env: flatten, normalise, rescale, record episode statistics.

    python examples/clients/gymnasium_wrappers.py

The wrappers see one Gymnasium `VectorEnv` (its info has a `_key` mask next to every key at every
level, as `SyncVectorEnv`'s does), so the chain works the same with `vectorization_mode="sync"`
(Gymnasium's loop over single envs) as with the default batched env.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium.wrappers import vector as vw

import crazyflow_envs  # noqa: F401 - registers the ids


def make_env(num_envs: int = 64, vectorization_mode: str = "vector_entry_point", **env_kwargs) -> vw.VectorWrapper:
    """DroneReachPos-v0 (NextStep autoreset) under the wrapper chain."""
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=num_envs, vectorization_mode=vectorization_mode, **env_kwargs)
    env = vw.FlattenObservation(env)  # or obs_mode="box" on the env itself
    env = vw.NormalizeObservation(env)
    env = vw.NormalizeReward(env)
    env = vw.RescaleAction(env, min_action=np.float32(-2.0), max_action=np.float32(2.0))
    return vw.RecordEpisodeStatistics(env)


if __name__ == "__main__":
    env = make_env()
    obs, info = env.reset(seed=0)
    for _ in range(600):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if "episode" in info:
            print("episode returns:", info["episode"]["r"][info["_episode"]])
    env.close()
