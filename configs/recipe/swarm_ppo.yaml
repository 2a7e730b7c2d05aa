# @package _global_
# Parameter-sharing PPO on the 8-drone swarm (python train.py env=swarm): 128 worlds x 8 drones =
# 1024 SB3 entries, a linearly decaying learning rate and wider networks. Seed 0 on the 2-core CPU:
# 89 % formation success, 0.24 collisions per episode (zero actions: 0 %, 1.88) after 30M agent
# steps in 18 min (BENCHMARKS.md "Swarm"). The best evaluation is kept as best_model.zip.
env:
  num_envs: 128
agent:
  learning_rate: 0.0005
  learning_rate_schedule: linear
  net_arch: [128, 128]
  total_timesteps: 30000000
  kwargs:
    batch_size: 16384
    n_epochs: 5
eval_every: 3000000
eval_episodes: 64
checkpoint_every: 3000000
