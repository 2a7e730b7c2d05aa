# python train.py                      PPO on DroneReachPos-v0
# python train.py env=landing agent=sac seed=3
# python train.py -m seed=0,1,2
defaults:
  - train_schema
  - env: reach_pos
  - agent: ppo
  - _self_
  - optional recipe: ${env}_${agent}   # tuned per task and algorithm (configs/recipe/); wins over the values below

seed: 0
eval_every: 100000
eval_episodes: 256
success_threshold: 0.95
checkpoint_every: 200000
resume: null
record: true
torch_threads: 1   # PyTorch threads; more fight JAX for the cores (see agents/config.py)

hydra:
  run:
    dir: runs/${env.name}-${agent.name}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: runs/multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${env.name}-${agent.name}-seed${seed}
  job:
    chdir: false
