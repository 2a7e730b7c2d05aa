# @package _global_
# Each run of a multirun (`-m`) as one Ray task, through Hydra's Ray launcher:
#   pip install hydra-ray-launcher
#   ray start --head                                  # or join an existing cluster
#   python train.py -m launcher=ray seed=0,1,2,3
#   python train.py -m launcher=ray sweep=ppo_optuna hydra.sweeper.n_jobs=4
# Ray copies the job to its workers by pickling; the envs support it (tests/envs/test_conventions.py).
defaults:
  - override /hydra/launcher: ray

hydra:
  launcher:
    ray:
      init:
        address: null   # null: a local Ray inside the process; "auto": the cluster `ray start` joined
      remote:
        num_cpus: 4     # per run: the simulator uses every core it is given
        num_gpus: 0     # 1 to give each run a GPU
