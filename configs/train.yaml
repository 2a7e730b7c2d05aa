# python train.py                      PPO on DroneReachPos-v0
# python train.py env=landing seed=3
# python train.py -m seed=0,1,2
# python train.py -m sweep=ppo_optuna     optuna search (configs/sweep/ppo_optuna.yaml)
defaults:
  - train_schema
  - env: reach_pos
  - agent: ppo
  - _self_
  - optional recipe: ${env}_${agent}   # tuned per task and algorithm (configs/recipe/); wins over the values below
  - sweep: null      # sweep=ppo_optuna: an optuna search (configs/sweep/; needs the `sweep` extra)
  - launcher: null   # launcher=slurm or launcher=ray: where multirun jobs run (configs/launcher/)
  - override hydra/job_logging: none   # no train.log; library log lines (JAX's backend probing) stay quiet

seed: 0
eval_every: 100000
eval_episodes: 256
success_threshold: 0.95
checkpoint_every: 200000
resume: null
record: true
torch_threads: 1   # PyTorch threads; more fight JAX for the cores (see agents/config.py)

objective: success_rate   # what train.py returns to a sweeper (hydra/sweeper=optuna maximises it)

hydra:
  run:   # the suffix is per process: two runs started in the same second get two folders
    dir: runs/${env.name}-${agent.name}/${now:%Y%m%d-%H%M%S}-${run_suffix:}
  sweep:
    dir: runs/multirun/${now:%Y%m%d-%H%M%S}-${run_suffix:}
    subdir: ${hydra.job.num}-${env.name}-${agent.name}-seed${seed}   # the job number: trials never share a folder
  job:
    chdir: false
  output_subdir: null   # the run folder holds the run's own files only (config.yaml is the resolved config)
