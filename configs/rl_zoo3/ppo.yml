# rl-zoo3 hyperparameters for PPO on our ids (rl-zoo3's format: one entry per env id).
#   python -m rl_zoo3.train --algo ppo --env DroneReachPos-v0 --gym-packages crazyflow_envs \
#       --conf-file configs/rl_zoo3/ppo.yml -f logs/
# The values follow configs/agent/ppo.yaml (what train.py uses). rl-zoo3 builds one single-world env
# per entry of n_envs (a DummyVecEnv), so it runs far fewer envs than train.py's one batched env of
# 256; the flat Box observation (obs_mode: box) lets SB3's MlpPolicy take it as it is.
DroneReachPos-v0:
  env_kwargs:
    obs_mode: box
  normalize: true
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_steps: 64
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)"

DroneReachVel-v0:
  env_kwargs:
    obs_mode: box
  normalize: true
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_steps: 64
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)"

DroneLanding-v0:
  env_kwargs:
    obs_mode: box
  normalize: true
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_steps: 64
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)"

DroneFigureEightTrajectory-v0:
  env_kwargs:
    obs_mode: box
  normalize: true
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_steps: 64
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)"
