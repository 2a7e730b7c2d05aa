defaults:
  - /env_schema@_here_
name: landing
id: DroneLanding-v0
num_envs: 256
kwargs: {}
