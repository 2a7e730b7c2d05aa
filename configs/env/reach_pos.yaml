defaults:
  - env_schema
name: reach_pos
id: DroneReachPos-v0
num_envs: 256
kwargs: {}
