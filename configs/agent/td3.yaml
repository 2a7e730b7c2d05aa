defaults:
  - /agent_schema@_here_
name: td3
total_timesteps: 1000000   # ReachPos has its own recipe (configs/recipe/reach_pos_td3.yaml: 95 % in ~46 min on 2 cores)
learning_rate: 0.0003
net_arch: [256, 256]
activation: relu
log_std_init: -1.0
kwargs:
  buffer_size: 1000000   # transitions; 156 B each for ReachPos (agents/replay.py): 156 MB in memory, saved by what it holds
  batch_size: 1024
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 8
  learning_starts: 10000
