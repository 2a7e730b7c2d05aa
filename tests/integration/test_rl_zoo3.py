"""rl-zoo3 trains and replays on our ids with the commands and hyperparameter file in docs/rl-libraries.md."""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
# A tiny budget on top of the documented commands (argparse keeps an option's last value).
TINY_TRAIN = ["-n", "128", "--hyperparams", "n_envs:2", "n_steps:32", "batch_size:64", "n_epochs:1",
              "--eval-freq", "-1", "--seed", "0"]  # fmt: skip
TINY_ENJOY = ["-n", "40", "--no-render"]


def documented_commands() -> list[list[str]]:
    """The `python -m rl_zoo3...` lines of the rl-zoo3 block in docs/rl-libraries.md."""
    text = (ROOT / "docs" / "rl-libraries.md").read_text().split("\n## rl-zoo3\n", 1)[1]
    block = re.search(r"```bash\n(.*?)```", text, re.DOTALL).group(1)
    return [shlex.split(line) for line in block.splitlines() if line.startswith("python -m rl_zoo3.")]


def _run(argv: list[str], monkeypatch) -> None:
    module = argv[2]  # ["python", "-m", "rl_zoo3.train", ...]
    entry = {"rl_zoo3.train": "train", "rl_zoo3.enjoy": "enjoy"}[module]
    main = getattr(__import__(module, fromlist=[entry]), entry)
    monkeypatch.setattr(sys, "argv", [module, *argv[3:]])
    main()


def test_rl_zoo3_train_then_enjoy(tmp_path, monkeypatch):
    pytest.importorskip("rl_zoo3", reason="rl-zoo3 is not installed (the clients extra)")
    monkeypatch.chdir(ROOT)  # the documented commands run from the repository root
    train, enjoy = documented_commands()
    assert "--gym-packages" in train and "crazyflow_envs" in train and "--gym-packages" in enjoy
    logs = str(tmp_path / "logs")
    swap = lambda argv: [logs if a == "logs/" else a for a in argv]
    _run(swap(train) + TINY_TRAIN, monkeypatch)
    run = tmp_path / "logs" / "ppo" / "DroneReachPos-v0_1"
    assert (run / "DroneReachPos-v0.zip").is_file() and (run / "DroneReachPos-v0" / "vecnormalize.pkl").is_file()
    saved = (run / "DroneReachPos-v0" / "config.yml").read_text()
    assert "obs_mode" in saved  # the hyperparameter file's env_kwargs reached the env
    _run(swap(enjoy) + TINY_ENJOY, monkeypatch)
