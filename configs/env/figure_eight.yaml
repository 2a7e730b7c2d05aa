defaults:
  - /env_schema@_here_
name: figure_eight
id: DroneFigureEightTrajectory-v0
num_envs: 256
kwargs: {}
