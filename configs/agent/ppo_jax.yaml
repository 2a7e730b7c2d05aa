# JAX-native PPO (agents/ppo_jax.py): the SB3 ReachPos recipe, rollout + GAE + updates in one jitted function.
defaults:
  - /agent_schema@_here_
name: ppo_jax
total_timesteps: 3000000
learning_rate: 0.001
net_arch: [64, 64]
activation: tanh
log_std_init: -1.0
kwargs:
  n_steps: 64
  n_epochs: 10
  n_minibatches: 4   # 256 envs x 64 steps / 4 = SB3's batch_size 4096
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
