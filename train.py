"""Train a policy: `python train.py` (PPO on DroneReachPos-v0), `python train.py env=landing agent=sac`.

Hydra composes configs/train.yaml; every run writes into its own folder under runs/: the model,
config.yaml, TensorBoard logs, learning_curve.png, summary.json and an evaluation recording.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from agents.config import JAX_AGENTS, TrainSettings, register_configs

register_configs()


def run(cfg: DictConfig) -> dict:
    """Validate the composed config and train; returns the run summary."""
    settings: TrainSettings = OmegaConf.to_object(cfg)  # runs the dataclasses' validation
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(OmegaConf.to_container(cfg, resolve=True), sort_keys=False))
    if settings.agent.name in JAX_AGENTS:
        from agents.jax_training import train_jax

        summary = train_jax(settings, run_dir)
    else:
        from agents.training import train_sb3

        summary = train_sb3(settings, run_dir)
    if settings.record:
        from agents.recording import record_evaluation

        record_evaluation(settings, run_dir)
    print(f"run folder: {run_dir}\n" + yaml.safe_dump(summary, sort_keys=False), end="")
    return summary


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> None:
    """Hydra entry point; user errors end with one line on stderr and exit status 2."""
    try:
        run(cfg)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
