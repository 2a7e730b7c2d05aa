"""A two-trial optuna sweep of train.py (configs/sweep/ppo_optuna.yaml) keeps both trials' run folders."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def test_two_trial_optuna_sweep_keeps_both_trials(tmp_path):
    pytest.importorskip(
        "hydra_plugins.hydra_optuna_sweeper",
        reason="Hydra's optuna sweeper is not installed: the `sweep` extra (it caps optuna<3, rl-zoo3 needs "
        "optuna>=3, so it lives in its own environment; see docs/training.md)",
    )
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "sweep=ppo_optuna", f"hydra.sweep.dir={tmp_path}",
           "hydra.sweeper.n_trials=2", "hydra.sweeper.sampler.n_startup_trials=2", "record=false",
           "env.num_envs=16", "agent.total_timesteps=256", "agent.kwargs.n_steps=16", "agent.kwargs.batch_size=128",
           "eval_episodes=8", "eval_every=256", "checkpoint_every=256"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          timeout=600, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    trials = sorted(p for p in tmp_path.iterdir() if (p / "summary.json").is_file())
    assert [p.name.split("-")[0] for p in trials] == ["0", "1"], list(tmp_path.iterdir())
    configs = [(p / "config.yaml").read_text() for p in trials]
    assert configs[0] != configs[1]  # the sampler drew two different points
    for p in trials:
        assert json.loads((p / "summary.json").read_text())["env_steps"] >= 256
    assert "Best value" in proc.stdout + proc.stderr


def test_slurm_launcher_config_composes_with_the_sweep():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="hydra-submitit-launcher is not installed")
    cmd = [sys.executable, str(ROOT / "train.py"), "launcher=slurm", "sweep=ppo_optuna", "--cfg", "hydra"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          timeout=300, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "submitit_launcher.SlurmLauncher" in proc.stdout and "optuna_sweeper.OptunaSweeper" in proc.stdout
    assert "cpus_per_task: 8" in proc.stdout and "direction: maximize" in proc.stdout
