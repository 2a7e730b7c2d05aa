"""Runs a user can trust: interrupts end cleanly and resume in place, run folders never collide, errors are one line."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
TINY = ("record=false", "env.num_envs=16", "eval_episodes=8", "eval_every=256", "checkpoint_every=100000")
TINY_PPO = ("agent.kwargs.n_steps=16", "agent.kwargs.batch_size=128", "agent.kwargs.n_epochs=1")
TINY_PPO_JAX = ("agent=ppo_jax", "agent.kwargs.n_steps=16", "agent.kwargs.n_epochs=1")
HINT = re.compile(r"^interrupted at (\d+) steps; resume with: python train\.py resume=(\S+)$")
ENV = dict(os.environ, PYTHONPATH=str(ROOT))

sys.path.insert(0, str(ROOT))


def _cmd(*overrides: str) -> list[str]:
    return [sys.executable, str(ROOT / "train.py"), *overrides]


def _start(run_dir: Path, *overrides: str, cwd: Path = ROOT) -> subprocess.Popen:
    err = (run_dir.parent / f"{run_dir.name}.stderr").open("w")
    return subprocess.Popen(_cmd(f"hydra.run.dir={run_dir}", *TINY, *overrides), stdout=subprocess.DEVNULL,
                            stderr=err, text=True, env=ENV, cwd=cwd)  # fmt: skip


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 600) -> None:
    t0 = time.monotonic()
    while not path.exists():
        assert proc.poll() is None, f"train.py ended ({proc.returncode}) before {path.name} appeared"
        assert time.monotonic() - t0 < timeout, f"no {path.name} after {timeout} s"
        time.sleep(0.05)


def _interrupt(proc: subprocess.Popen, run_dir: Path, sig: int = signal.SIGINT) -> int:
    """Send `sig`, check the clean ending (exit status, the one line, no traceback); the steps it reports."""
    proc.send_signal(sig)
    t0 = time.monotonic()
    proc.wait(timeout=120)
    waited = time.monotonic() - t0
    stderr = (run_dir.parent / f"{run_dir.name}.stderr").read_text()
    assert proc.returncode == 128 + sig, stderr[-2000:]
    assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr[-2000:]
    lines = [ln for ln in stderr.replace("\r", "\n").splitlines() if ln.startswith("interrupted")]
    assert len(lines) == 1, stderr[-2000:]
    m = HINT.match(lines[0])
    assert m and Path(m.group(2)) == run_dir, lines[0]
    assert waited < 60, f"took {waited:.0f} s to stop"  # a bound on hanging, not a timing figure
    return int(m.group(1))


def _resume(run_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    """The command the interrupt line prints (plus `overrides`), run to its end."""
    return subprocess.run(_cmd(f"resume={run_dir}", *overrides), capture_output=True, text=True, env=ENV, cwd=ROOT,
                          timeout=900)  # fmt: skip


def _evaluated_steps(run_dir: Path) -> list[int]:
    return [h["env_steps"] for h in json.loads((run_dir / "evaluations.json").read_text())]


@pytest.mark.integration
def test_sigint_during_training_saves_and_resumes_in_the_same_folder(tmp_path):
    run = tmp_path / "run"
    proc = _start(run, *TINY_PPO, "agent.total_timesteps=4096")
    _wait_for(run / "evaluations.json", proc)  # the first evaluation (256 steps) is done: training runs
    steps = _interrupt(proc, run)
    assert steps >= 256
    assert (run / "checkpoints" / f"model_{steps}_steps.zip").exists()
    assert (run / "checkpoints" / f"model_vecnormalize_{steps}_steps.pkl").exists()
    done = _resume(run)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] >= 4096 and summary["resumed_from"].endswith(f"model_{steps}_steps.zip")
    evaluated = _evaluated_steps(run)
    assert evaluated == sorted(evaluated) and evaluated[0] == 256 and evaluated[-1] == summary["env_steps"]
    assert len(list((run / "tb").rglob("events.out.tfevents*"))) >= 1
    assert (run / "model.zip").exists() and (run / "best_model.zip").exists()


@pytest.mark.integration
def test_sigint_at_start_up_leaves_a_resumable_folder(tmp_path):
    run = tmp_path / "run"
    proc = _start(run, *TINY_PPO, "agent.total_timesteps=256")
    _wait_for(run / "config.yaml", proc)  # claimed: importing SB3 and compiling the env follow
    time.sleep(1.0)
    assert _interrupt(proc, run) == 0
    assert not (run / "summary.json").exists()
    done = _resume(run)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((run / "summary.json").read_text())["env_steps"] >= 256


@pytest.mark.slow
@pytest.mark.integration
def test_sigterm_during_training_saves_and_resumes(tmp_path):
    run = tmp_path / "run"
    proc = _start(run, *TINY_PPO, "agent.total_timesteps=100000")
    _wait_for(run / "evaluations.json", proc)
    steps = _interrupt(proc, run, signal.SIGTERM)
    done = _resume(run, f"agent.total_timesteps={steps + 512}")
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((run / "summary.json").read_text())["env_steps"] >= steps + 512


@pytest.mark.slow
@pytest.mark.integration
def test_ppo_jax_sigint_at_start_up_and_during_training_then_resume(tmp_path):
    run = tmp_path / "run"
    proc = _start(run, *TINY_PPO_JAX, "agent.total_timesteps=1000000")
    _wait_for(run / "config.yaml", proc)
    time.sleep(1.0)  # importing JAX or compiling the learner
    assert _interrupt(proc, run) == 0
    (run.parent / "run.stderr").unlink()
    proc = subprocess.Popen(_cmd(f"resume={run}"), stdout=subprocess.DEVNULL, text=True, env=ENV, cwd=ROOT,
                            stderr=(run.parent / "run.stderr").open("w"))  # fmt: skip
    _wait_for(run / "evaluations.json", proc)
    steps = _interrupt(proc, run)
    assert steps >= 256 and (run / "checkpoints" / f"model_{steps}_steps.zip").exists()
    done = _resume(run, f"agent.total_timesteps={steps + 512}")
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] == steps + 512 and summary["resumed_from"].endswith(f"model_{steps}_steps.zip")
    evaluated = _evaluated_steps(run)
    assert evaluated == sorted(evaluated) and evaluated[-1] == steps + 512


@pytest.mark.slow
@pytest.mark.integration
def test_two_runs_started_together_on_the_default_pattern_keep_both(tmp_path):
    procs = [
        subprocess.Popen(
            _cmd(*TINY, *TINY_PPO, "agent.total_timesteps=256", f"seed={seed}"),
            cwd=tmp_path,
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for seed in (0, 1)
    ]
    for p in procs:
        _, err = p.communicate(timeout=900)
        assert p.returncode == 0, err[-2000:]
    folders = sorted((tmp_path / "runs" / "reach_pos-ppo").iterdir())
    assert len(folders) == 2
    seeds = set()
    for folder in folders:
        summary = json.loads((folder / "summary.json").read_text())
        assert yaml.safe_load((folder / "config.yaml").read_text())["seed"] == summary["seed"]
        assert (folder / "model.zip").exists() and _evaluated_steps(folder)[-1] == summary["env_steps"]
        seeds.add(summary["seed"])
    assert seeds == {0, 1}


def test_a_run_folder_is_claimed_once(tmp_path):
    from agents import runs

    runs.claim(tmp_path / "a", "seed: 0\n")
    with pytest.raises(ValueError, match="already holds a run; continue it with resume="):
        runs.claim(tmp_path / "a", "seed: 1\n")
    assert (tmp_path / "a" / "config.yaml").read_text() == "seed: 0\n"
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="is not empty"):
        runs.claim(tmp_path / "b", "seed: 0\n")
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["notes.txt"]


def _saved_run(tmp_path: Path, *overrides: str) -> Path:
    """A run folder with the config.yaml train.py writes for `overrides` (and no checkpoint yet)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import train  # noqa: F401  (registers the schemas and the run_suffix resolver)

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=list(overrides))
    run = tmp_path / "saved"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(OmegaConf.to_container(cfg, resolve=False)))
    return run


@pytest.mark.parametrize(
    "override, match",
    [
        ("env=landing", r"keeps its env \(reach_pos\)"),
        ("agent=sac", r"keeps its agent \(ppo\)"),
        ("env.num_envs=8", r"was trained with env="),
        ("agent.net_arch=[8,8]", r"agent.net_arch=\[64, 64\], this command asks for \[8, 8\]"),
        ("agent.activation=relu", r"agent.activation=tanh"),
        ("+env.kwargs.max_episode_time=2", r"was trained with env="),
    ],
)
def test_resume_refuses_a_changed_env_agent_or_network(tmp_path, override, match):
    run = _saved_run(tmp_path)
    proc = subprocess.run(_cmd(f"resume={run}", override), capture_output=True, text=True, env=ENV, cwd=tmp_path,
                          timeout=300)  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert re.search(match, proc.stderr), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert sorted(p.name for p in run.iterdir()) == ["config.yaml"]
    assert not list((tmp_path / "runs").rglob("*"))  # Hydra's new folder for this command is gone


def test_resume_keeps_the_saved_settings_and_applies_the_budget(tmp_path):
    from agents import runs

    run = _saved_run(tmp_path, "agent=sac", "env=landing", "seed=3")
    merged = runs.resume_settings(run, [f"resume={run}", "agent.total_timesteps=2048", "env=landing"], {"env", "agent"})
    assert merged["agent"]["name"] == "sac" and merged["env"]["id"] == "DroneLanding-v0" and merged["seed"] == 3
    assert merged["agent"]["total_timesteps"] == 2048 and merged["resume"] == str(run)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["agent.learning_rat=0.1"], "Key 'learning_rat' not in 'AgentSettings'"),
        (["seed=abc"], "seed=abc"),
        (["env=moon_landing"], "Could not find 'env/moon_landing' (available: figure_eight, gate, landing"),
        (["env=env_schema"], "Could not find 'env/env_schema'"),
        (["agent=agent_schema"], "Could not find 'agent/agent_schema'"),
        (["seed=[1"], "seed=[1"),
        (["objective=loss"], "objective='loss' is unknown"),
        (["+env.kwargs.bogus=1"], "unexpected keyword argument 'bogus'"),
    ],
)
def test_config_errors_are_one_line_and_exit_2_leaving_no_folder(tmp_path, overrides, message):
    run = tmp_path / "run"
    proc = subprocess.run(_cmd(f"hydra.run.dir={run}", *TINY, *overrides), capture_output=True, text=True, env=ENV,
                          cwd=ROOT, timeout=600)  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("error: ") and message in proc.stderr, proc.stderr
    assert not run.exists()


def test_help_and_cfg_still_work():
    out = subprocess.run(_cmd("--help"), capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    groups = "env: figure_eight, gate, landing, reach_pos, reach_pos_body_rate, reach_vel, swarm"
    assert out.returncode == 0 and groups in out.stdout
    assert "schema" not in out.stdout.split("== Config ==")[0]
    out = subprocess.run(_cmd("--cfg", "job", "seed=7"), capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    assert out.returncode == 0 and yaml.safe_load(out.stdout)["seed"] == 7


def test_sweep_trials_get_their_own_folders():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import train  # noqa: F401

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", return_hydra_config=True)
    hydra = OmegaConf.to_container(cfg.hydra, resolve=False)
    assert "${hydra.job.num}" in hydra["sweep"]["subdir"] and "${run_suffix:}" in hydra["run"]["dir"]


@pytest.mark.parametrize(
    "text, match",
    [("", "has no env.id"), ("- 1\n- 2\n", "has no env.id"), ("env: {id: DroneReachPos-v0}\n", "has no agent.name"),
     ("env: [1\n", "is not valid YAML")],
)  # fmt: skip
def test_evaluate_cli_on_a_broken_config_is_one_line(tmp_path, text, match):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "model_100_steps.zip").write_bytes(b"")
    (run / "config.yaml").write_text(text)
    proc = subprocess.run([sys.executable, "-m", "agents.evaluate", f"run_dir={run}"], capture_output=True, text=True,
                          env=ENV, cwd=ROOT, timeout=300)  # fmt: skip
    assert proc.returncode == 2 and match in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_checkpoint_and_evaluate_import_without_a_cycle():
    code = "import agents.checkpoint, sys; assert 'agents.evaluate' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], env=ENV, cwd=ROOT, timeout=300).returncode == 0
