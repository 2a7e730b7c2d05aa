defaults:
  - /env_schema@_here_
name: reach_pos
id: DroneReachPos-v0
num_envs: 256
kwargs: {}
