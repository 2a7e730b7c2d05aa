# @package _global_
# TD3 (Stable-Baselines3) on ReachPos (python train.py agent=td3): 64 envs, 4 updates of 256 samples
# per env step on 128x128 networks. Seed 0 on the 2-core CPU: 97.7 % held-out success after 1.15M env
# steps, 46 min of wall time at a load of 4-8 (BENCHMARKS.md "SAC and TD3"); one seed measured.
env:
  num_envs: 64
agent:
  total_timesteps: 1500000
  net_arch: [128, 128]
  kwargs:
    buffer_size: 400000   # 156 B per transition: 62 MB
    batch_size: 256
    gradient_steps: 4
    learning_starts: 2000
eval_every: 50000
