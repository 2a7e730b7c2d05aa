defaults:
  - /env_schema@_here_
name: reach_vel
id: DroneReachVel-v0
num_envs: 256
kwargs: {}
