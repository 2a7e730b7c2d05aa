defaults:
  - env_schema
name: landing
id: DroneLanding-v0
num_envs: 256
kwargs: {}
