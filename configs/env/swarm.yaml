# PettingZoo swarm (crazyflow_envs.swarm), trained with one shared policy: every (world, drone) is
# one SB3 entry (agents/swarm_vec_env.py). num_envs counts worlds; the batch has num_envs * n_drones entries.
# python train.py env=swarm
defaults:
  - /env_schema@_here_
name: swarm
id: DroneSwarm-v0
num_envs: 64
kwargs:
  n_drones: 8
  n_neighbors: 4
  max_episode_time: 8.0
  formation: random
  spacing: [0.4, 0.6]
norm_obs: true
norm_reward: true
