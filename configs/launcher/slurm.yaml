# @package _global_
# Each run of a multirun (`-m`) as one SLURM job, through Hydra's submitit launcher:
#   pip install -e ".[train,sweep]"   (hydra-submitit-launcher)
#   python train.py -m launcher=slurm seed=0,1,2,3 hydra.launcher.partition=gpu
#   python train.py -m launcher=slurm sweep=ppo_optuna hydra.sweeper.n_jobs=8   # 8 trials at a time
# Jobs start from the submitting folder; their logs go to <sweep dir>/.submitit/.
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    timeout_min: 240
    nodes: 1
    tasks_per_node: 1
    cpus_per_task: 8       # the simulator uses every core it is given
    gpus_per_node: 1       # 0 for CPU-only nodes
    mem_gb: 32
    partition: null        # your cluster's partition
    array_parallelism: 64  # jobs of one sweep running at once
    setup: []              # shell lines run before each job, e.g. ["module load cuda", "source venv/bin/activate"]
