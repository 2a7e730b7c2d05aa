# @package _global_
# APG on ReachPos: its gradients are low-variance, so 64 worlds per update reach 95 % success in
# ~3x fewer env steps than 256 (307k vs 852k, seed 0; BENCHMARKS.md "JAX-native training").
env:
  num_envs: 64
