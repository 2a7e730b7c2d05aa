defaults:
  - env_schema
name: figure_eight
id: DroneFigureEightTrajectory-v0
num_envs: 256
kwargs: {}
