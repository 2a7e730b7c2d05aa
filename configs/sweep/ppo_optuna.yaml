# @package _global_
# Optuna search over PPO's main knobs, maximising train.py's return value (`objective`: the final
# evaluation's success rate; `objective=mean_return` for tasks where it stays 0 early on).
# Needs the `sweep` extra (Hydra's optuna sweeper): pip install -e '.[train,sweep]'
#   python train.py -m sweep=ppo_optuna                         # 20 trials, one after the other
#   python train.py -m sweep=ppo_optuna hydra.sweeper.n_trials=50 agent.total_timesteps=1000000
#   python train.py -m sweep=ppo_optuna launcher=slurm           # trials as SLURM jobs (configs/launcher/)
# Each trial gets its own folder runs/multirun/<date>-<time>-<suffix>/<job>-<env>-<agent>-seed<seed>/.
defaults:
  - override /hydra/sweeper: optuna

hydra:
  sweeper:
    direction: maximize
    study_name: ${env.name}-${agent.name}
    storage: null   # e.g. sqlite:///runs/optuna.db to keep the study and resume it
    n_trials: 20
    n_jobs: 1       # trials launched at once (the launcher runs them; >1 needs a parallel launcher)
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 5
    params:   # Hydra's override grammar: interval() is continuous, tag(log, ...) log-scaled
      agent.learning_rate: tag(log, interval(1e-4, 3e-3))
      agent.kwargs.n_epochs: choice(5, 10, 20)
      agent.kwargs.gae_lambda: interval(0.9, 0.99)
      agent.kwargs.clip_range: choice(0.1, 0.2, 0.3)
      agent.log_std_init: interval(-2.0, 0.0)
