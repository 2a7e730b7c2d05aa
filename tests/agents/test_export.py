"""Policy export: the C file and the ONNX model act like the Python policy on 1,000 recorded observations."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
from pathlib import Path

import jax
import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents.checkpoint import load_run_policy
from agents.config import AgentSettings, EnvSettings, TrainSettings
from agents.export import export, main
from agents.factory import make_algorithm
from agents.vec_env import make_sb3_vec_env

ENV_ID = "DroneReachPos-v0"
N_OBS = 16  # ang_vel 3, difference_to_goal 3, pos 3, quat 4, vel 3
#: float32 arithmetic in another order (C, onnxruntime) than torch / XLA; the issue's bar.
ATOL = 1e-5
CC = shutil.which("cc")

MAIN_C = """\
#include <stdio.h>
void crazyflow_policy(const float obs[%d], float action[4]);
int main(void) {
    float obs[%d], action[4];
    while (fread(obs, sizeof(float), %d, stdin) == %d) {
        crazyflow_policy(obs, action);
        fwrite(action, sizeof(float), 4, stdout);
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def observations():
    """1,000 observations of the env under random actions (drones tumbling, crashing and resetting)."""
    env = make_sb3_vec_env(ENV_ID, 40, seed=1)
    rng = np.random.default_rng(1)
    obs = [env.reset()]
    for _ in range(24):
        obs.append(env.step(rng.uniform(-1, 1, (40, 4)).astype(np.float32))[0])
    env.close()
    out = np.concatenate(obs)
    assert out.shape == (1000, N_OBS)
    return out


def _write_config(run: Path, settings: TrainSettings) -> None:
    """config.yaml as train.py writes it (the resolved settings)."""
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump(dataclasses.asdict(settings), sort_keys=False))


def _sb3_run(run: Path, agent: str, activation: str) -> None:
    """A run folder of a briefly trained SB3 model, saved like agents.training (model.zip, vecnormalize.pkl)."""
    kwargs = {"ppo": {"n_steps": 16, "batch_size": 64, "n_epochs": 1},
              "sac": {"buffer_size": 1024, "learning_starts": 0, "batch_size": 32},
              "td3": {"buffer_size": 1024, "learning_starts": 0, "batch_size": 32}}[agent]  # fmt: skip
    settings = TrainSettings(env=EnvSettings(num_envs=16),
                             agent=AgentSettings(name=agent, net_arch=[32, 32], activation=activation, kwargs=kwargs))  # fmt: skip
    _write_config(run, settings)
    venv = VecNormalize(VecMonitor(make_sb3_vec_env(ENV_ID, 16, seed=0)), gamma=0.99)
    model = make_algorithm(settings.agent, venv, seed=0)
    model.learn(total_timesteps=256)
    # Large output weights drive some actions into the clip or the tanh's saturation.
    head = model.policy.action_net if agent == "ppo" else model.policy.actor.mu
    head = head if isinstance(head, torch.nn.Linear) else head[-2]
    with torch.no_grad():
        head.weight.mul_(30.0)
    model.save(run / "model.zip")
    venv.save(str(run / "vecnormalize.pkl"))
    venv.close()


def _jax_run(run: Path, agent: str, activation: str) -> None:
    """A run folder of a JAX agent, saved like agents.jax_training (model.zip with policy and statistics)."""
    from agents.jax_policy import save_policy
    from agents.jax_training import make_learner

    settings = TrainSettings(env=EnvSettings(num_envs=16),
                             agent=AgentSettings(name=agent, net_arch=[32, 32], activation=activation))  # fmt: skip
    _write_config(run, settings)
    learner, env = make_learner(settings)
    state = jax.jit(learner.init)(jax.random.key(0), env.state)
    _, stats = learner.actor_params(state)  # the running statistics of the first observations
    obs_dim = int(stats.mean.shape[0])
    spec = learner.spec(obs_dim)
    actor = spec.actor(out_scale=5.0).init(jax.random.key(1), np.zeros((1, obs_dim), np.float32))
    save_policy(run / "model.zip", spec, actor, stats, extra={"env_steps": 0})
    env.close()


RUNS = [("ppo", "tanh"), ("sac", "relu"), ("td3", "elu"), ("ppo_jax", "elu"), ("apg", "silu")]


@pytest.fixture(scope="module", params=RUNS, ids=[f"{a}-{act}" for a, act in RUNS])
def run(request, tmp_path_factory):
    agent, activation = request.param
    path = tmp_path_factory.mktemp(agent) / "run"
    (_jax_run if agent in ("ppo_jax", "apg") else _sb3_run)(path, agent, activation)
    return path


def _inputs(observations):
    """The recorded observations, then the same scaled far beyond the env's bounds (the export clips them)."""
    return np.concatenate([observations, 30.0 * observations[:100]]).astype(np.float32)


def _expected(run, inputs):
    """The Python policy (agents.checkpoint.load_run_policy) on the inputs clipped to the env's bounds."""
    import gymnasium

    policy, _ = load_run_policy(str(run))
    space = gymnasium.spaces.flatten_space(gymnasium.make_vec(ENV_ID, num_envs=1).unwrapped.single_observation_space)
    return np.asarray(policy(np.clip(inputs, space.low, space.high)), np.float32)


@pytest.mark.integration
def test_c_file_compiles_and_matches_the_python_policy(run, observations, tmp_path):
    if CC is None:
        pytest.skip("no system C compiler (cc) on PATH")
    source = export(str(run), "c", tmp_path / "policy.c")
    text = source.read_text()
    assert [line for line in text.splitlines() if line.startswith("#include")] == ["#include <math.h>"]
    assert "obs[3:6]   difference_to_goal" in text and "[qx, qy, qz, qw]" in text and "50 Hz" in text
    (tmp_path / "main.c").write_text(MAIN_C % ((N_OBS,) * 4))
    exe = tmp_path / "policy"
    subprocess.run([CC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(exe),
                    str(tmp_path / "main.c"), str(source), "-lm"], check=True, capture_output=True)  # fmt: skip
    inputs = _inputs(observations)
    proc = subprocess.run([str(exe)], input=inputs.tobytes(), capture_output=True, check=True)
    actions = np.frombuffer(proc.stdout, np.float32).reshape(-1, 4)
    expected = _expected(run, inputs)
    assert actions.shape == expected.shape == (1100, 4)
    assert np.abs(expected).max() > 0.5  # the comparison covers large actions, not only ones near zero
    np.testing.assert_allclose(actions, expected, rtol=0, atol=ATOL)


@pytest.mark.integration
def test_onnx_model_matches_the_python_policy(run, observations, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    path = export(str(run), "onnx", tmp_path / "policy.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"] and [o.name for o in session.get_outputs()] == ["action"]
    inputs = _inputs(observations)
    (actions,) = session.run(["action"], {"obs": inputs})
    np.testing.assert_allclose(actions, _expected(run, inputs), rtol=0, atol=ATOL)
    # one observation at a time, as on the drone
    (single,) = session.run(["action"], {"obs": inputs[:1]})
    np.testing.assert_allclose(single, actions[:1], rtol=0, atol=ATOL)


def test_contract_documents_the_action_scaling(tmp_path):
    """The attitude command the header promises is the one the env computes for the same action."""
    from agents.export import action_mapping
    from crazyflow_envs.actions import ActionScale

    import gymnasium

    env = gymnasium.make_vec(ENV_ID, num_envs=1).unwrapped
    offset, slope = action_mapping(env)
    scale = ActionScale()
    np.testing.assert_allclose(np.diag(slope)[:3], [scale.max_tilt, scale.max_tilt, scale.max_yaw], rtol=1e-6)
    np.testing.assert_allclose(offset[:3], 0.0)
    weight = float(env.sim.default_data.params.mass.ravel()[0]) * 9.81
    assert 0.5 * weight < offset[3] < 1.5 * weight and slope[3, 3] > 0  # thrust centred on hover
    env.close()


def test_cli_writes_the_file_and_reports_bad_input_in_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    _jax_run(run, "ppo_jax", "tanh")
    assert main([str(run), "--format", "onnx"]) == 0
    assert (run / "policy.onnx").stat().st_size > 0
    assert capsys.readouterr().out.strip() == str(run / "policy.onnx")

    assert main([str(tmp_path / "missing"), "--format", "c"]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--format", "c"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main([str(run), "--format", "tflite"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "tflite" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(ValueError, match="format"):
        export(str(run), "tflite")
