# ReachPos flown with collective thrust and body rates (control="body_rate", docs/simulator/body-rate.md):
# the action space agile-flight RL finds transfers best to hardware; first-principles dynamics at 500 Hz.
defaults:
  - /env_schema@_here_
name: reach_pos_body_rate
id: DroneReachPos-v0
num_envs: 256
kwargs:
  control: body_rate
  dynamics: first_principles
