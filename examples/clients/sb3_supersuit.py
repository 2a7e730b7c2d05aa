"""The swarm under SuperSuit and Stable-Baselines3: one shared PPO policy for every drone.

    python examples/clients/sb3_supersuit.py

SuperSuit turns the PettingZoo `ParallelEnv` into a vector env with one entry per agent;
`black_death_v3` keeps a crashed drone's slot (zero observations) so the entry count stays fixed,
and `concat_vec_envs_v1` stacks copies of the swarm into one SB3 `VecEnv`. Keep `num_cpus=0` (or
1): both build the copies in this process. More would fork worker processes after JAX started,
which deadlocks.
"""

from __future__ import annotations

import supersuit as ss
from stable_baselines3 import PPO

from crazyflow_envs.swarm import parallel_env


def main(total_timesteps: int = 100_000, n_drones: int = 4, n_swarms: int = 2) -> PPO:
    """Train PPO on `n_swarms` copies of an `n_drones` swarm; return the model."""
    env = ss.black_death_v3(parallel_env(n_drones=n_drones, max_cycles=400))
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    env = ss.concat_vec_envs_v1(env, n_swarms, num_cpus=0, base_class="stable_baselines3")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, verbose=0)  # no seed=: SuperSuit's VecEnv has no seed()
    model.learn(total_timesteps)
    return model  # model.env is the SuperSuit VecEnv; close it when done


if __name__ == "__main__":
    main().env.close()
