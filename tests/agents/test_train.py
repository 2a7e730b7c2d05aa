"""Hydra composition of every config group, a tiny train.py run end to end, save/load and resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = str(ROOT / "configs")
ENVS = sorted(p.stem for p in (ROOT / "configs" / "env").glob("*.yaml"))
AGENTS = sorted(p.stem for p in (ROOT / "configs" / "agent").glob("*.yaml"))

sys.path.insert(0, str(ROOT))
import train  # noqa: E402, F401  (registers the structured configs with Hydra)


def _compose(overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("agent", AGENTS)
def test_every_config_group_composes_and_validates(env, agent):
    cfg = _compose([f"env={env}", f"agent={agent}"])
    settings = OmegaConf.to_object(cfg)
    assert settings.env.name == env and settings.agent.name == agent
    if agent in ("ppo", "sac", "td3"):
        from agents.factory import check_algorithm_kwargs

        check_algorithm_kwargs(settings.agent)


def test_default_is_ppo_on_reach_pos():
    settings = OmegaConf.to_object(_compose([]))
    assert settings.env.id == "DroneReachPos-v0" and settings.agent.name == "ppo"
    assert settings.success_threshold == 0.95


@pytest.mark.parametrize(
    "override, match",
    [
        ("env.num_envs=0", "num_envs"),
        ("agent.learning_rate=-1", "learning_rate"),
        ("agent.activation=sigmoid", "activation"),
        ("success_threshold=1.5", "success_threshold"),
        ("agent.learning_rate_schedule=cosine", "learning_rate_schedule"),
        ("agent=ppo_jax agent.learning_rate_schedule=linear", "learning_rate_schedule"),
    ],
)
def test_bad_values_fail_before_training(override, match):
    with pytest.raises(ValueError, match=match):
        OmegaConf.to_object(_compose(override.split()))


def test_linear_schedule_decays_sb3_learning_rate_to_zero():
    from agents.factory import learning_rate

    settings = OmegaConf.to_object(_compose(["agent.learning_rate=0.002", "agent.learning_rate_schedule=linear"]))
    schedule = learning_rate(settings.agent)
    # SB3 calls it with the remaining progress: 1 at the start, 0 at the end
    assert schedule(1.0) == pytest.approx(0.002) and schedule(0.25) == pytest.approx(0.0005) and schedule(0.0) == 0.0
    # constant: the plain value (env=landing: a pair without a recipe, configs/agent/ppo.yaml as it is)
    assert learning_rate(OmegaConf.to_object(_compose(["env=landing"])).agent) == 1e-3


def test_unknown_keys_fail_in_composition():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException):
        _compose(["agent.learning_rat=0.1"])
    with pytest.raises(ConfigCompositionException):
        _compose(["env=moon_landing"])


def test_unknown_algorithm_kwarg_fails_before_env():
    from agents.factory import check_algorithm_kwargs

    settings = OmegaConf.to_object(_compose(["+agent.kwargs.n_stepz=3"]))
    with pytest.raises(ValueError, match="n_stepz"):
        check_algorithm_kwargs(settings.agent)


TINY_PPO = ("agent.kwargs.n_steps=16", "agent.kwargs.batch_size=128", "agent.kwargs.n_epochs=1")


def _train(tmp_path, *overrides, agent=TINY_PPO):
    cmd = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={tmp_path}", "record=false",
           "env.num_envs=16", *agent, "eval_episodes=8", "eval_every=256", "checkpoint_every=256",
           *overrides]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("TF_CPP_MIN_LOG_LEVEL", None)  # set by JAX's import in this process; a user's shell has none
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=ROOT)


@pytest.mark.integration
def test_tiny_training_run_end_to_end_then_resume(tmp_path):
    run1 = tmp_path / "run1"
    proc = _train(run1, "agent.total_timesteps=512")
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((run1 / "summary.json").read_text())
    assert {"success_rate", "mean_return", "env_steps", "wall_s", "seed", "env", "agent"} <= set(summary)
    assert summary["env_steps"] >= 512 and summary["env"] == "DroneReachPos-v0"
    for name in ("model.zip", "vecnormalize.pkl", "config.yaml", "learning_curve.png", "evaluations.json",
                 "best_model.zip", "best_vecnormalize.pkl"):  # fmt: skip
        assert (run1 / name).exists(), name
    assert list((run1 / "tb").rglob("events.out.tfevents*"))
    assert list((run1 / "checkpoints").glob("model_*_steps.zip"))

    # Resume continues the step count in the same folder instead of starting over.
    first_evaluations = json.loads((run1 / "evaluations.json").read_text())
    proc = _train(tmp_path / "unused", "agent.total_timesteps=1024", f"resume={run1}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    # Its programs come from the compilation cache, and the console shows no loader noise about them.
    assert "cpu_aot_loader" not in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "unused").exists()
    run2 = run1
    resumed = json.loads((run2 / "summary.json").read_text())
    assert resumed["env_steps"] >= 1024 and resumed["resumed_from"] == str(run1 / "model.zip")
    evaluations = json.loads((run2 / "evaluations.json").read_text())
    steps = [h["env_steps"] for h in evaluations]
    assert steps == sorted(steps) and evaluations[: len(first_evaluations)] == first_evaluations  # appended

    # Save/load round trip: the loaded policy acts exactly like the saved one.
    from agents.checkpoint import load_run_policy

    policy_a, settings = load_run_policy(str(run2))
    policy_b, _ = load_run_policy(str(run2))
    obs = np.random.default_rng(0).normal(size=(5, 16)).astype(np.float32)
    np.testing.assert_array_equal(policy_a(obs), policy_b(obs))
    assert settings["agent"]["name"] == "ppo"

    # The best evaluated model loads with its own observation statistics.
    from agents.checkpoint import resolve_checkpoint, vecnormalize_path

    best, folder = resolve_checkpoint(str(run1 / "best_model.zip"))
    assert folder == run1 and vecnormalize_path(best) == run1 / "best_vecnormalize.pkl"
    best_policy, _ = load_run_policy(str(run1), str(best))
    assert np.all(np.isfinite(best_policy(obs)))

    # The evaluation CLI reports success rate and mean return.
    proc = subprocess.run([sys.executable, "-m", "agents.evaluate", f"run_dir={run2}", "episodes=4"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert 0.0 <= result["success_rate"] <= 1.0 and result["episodes"] == 4


@pytest.mark.integration
def test_off_policy_resume_restores_the_replay_buffer(tmp_path):
    run1, run2 = tmp_path / "run1", tmp_path / "run2"
    sac = ("agent=sac", "agent.net_arch=[16,16]", "agent.kwargs.learning_starts=64", "agent.kwargs.batch_size=32",
           "agent.kwargs.gradient_steps=1", "agent.kwargs.buffer_size=4096")  # fmt: skip
    proc = _train(run1, "agent.total_timesteps=768", agent=sac)
    assert proc.returncode == 0, proc.stderr[-2000:]
    buffers = sorted((run1 / "checkpoints").glob("model_replay_buffer_*_steps.pkl"))
    assert len(buffers) == 1  # only the newest checkpoint's buffer is kept
    assert (run1 / "replay_buffer.pkl").exists()
    proc = _train(run2, "agent.total_timesteps=1024", f"resume={run1}", agent=sac)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((run1 / "summary.json").read_text())["replay_buffer_restored"] == 768


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["env=moon"], "env"),
        (["agent=dqn"], "agent"),
        (["resume=/nonexistent/run"], "does not exist"),
        (["env.num_envs=0"], "num_envs"),
    ],
)
def test_bad_input_gives_one_clear_line(tmp_path, overrides, message):
    proc = _train(tmp_path / "bad", *overrides)
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_corrupt_checkpoint_gives_clear_error(tmp_path):
    from agents.checkpoint import load_run_policy

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("env: {id: DroneReachPos-v0}\nagent: {name: ppo}\n")
    (run / "checkpoints" / "model_100_steps.zip").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="could not be loaded"):
        load_run_policy(str(run))
