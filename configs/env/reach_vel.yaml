defaults:
  - env_schema
name: reach_vel
id: DroneReachVel-v0
num_envs: 256
kwargs: {}
