# Analytic policy gradient (agents/apg.py): jax.grad through `horizon` env steps of the sim per update.
defaults:
  - /agent_schema@_here_
name: apg
total_timesteps: 5000000
learning_rate: 0.003
net_arch: [64, 64]
activation: tanh
log_std_init: -1.0   # unused: the APG policy is deterministic
kwargs:
  horizon: 32
  gamma: 0.99
  max_grad_norm: 1.0
  action_noise: 0.0
