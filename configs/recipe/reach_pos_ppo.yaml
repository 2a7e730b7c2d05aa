# @package _global_
# SB3 PPO on ReachPos (the default python train.py): 3 epochs of 8 minibatches (2048) at lr 5e-3
# instead of configs/agent/ppo.yaml's 10 x 4 (4096) at 1e-3. Seeds 0, 1, 2 reach 95 % held-out
# success in 400k, 500k, 400k env steps (was 500k, 600k, 600k) at 0.48x the time per iteration
# (BENCHMARKS.md, issue #22 "Lever 3"). 2 epochs (0.39x) also pass, at 500k, 600k, 500k steps.
# Other tasks keep configs/agent/ppo.yaml.
agent:
  learning_rate: 0.005
  kwargs:
    n_epochs: 3
    batch_size: 2048
