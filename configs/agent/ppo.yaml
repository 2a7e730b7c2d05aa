defaults:
  - /agent_schema@_here_
name: ppo
total_timesteps: 3000000
learning_rate: 0.001
net_arch: [64, 64]
activation: tanh
log_std_init: -1.0
kwargs:
  n_steps: 64
  batch_size: 4096
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
