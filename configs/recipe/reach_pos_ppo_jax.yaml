# @package _global_
# JAX-native PPO on ReachPos (python train.py agent=ppo_jax): on a CPU the update is ~90 % of a
# 10-epoch iteration, so 2 epochs of 8 minibatches (2048) at lr 5e-3 instead of 10 x 4 at 1e-3.
# Seeds 0, 1, 2 reach 95 % held-out success in 459k, 459k, 459k env steps (was 459k, 573k, 803k)
# at ~0.2-0.26x the time per env step (BENCHMARKS.md, issue #22 "Lever 2"). Other tasks keep
# configs/agent/ppo_jax.yaml.
agent:
  learning_rate: 0.005
  kwargs:
    n_epochs: 2
    n_minibatches: 8
