"""Policy export: the C file and the ONNX model act like the Python policy on 1,000 recorded observations."""

from __future__ import annotations

import dataclasses
import re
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


def _sb3_run(run: Path, agent: str, activation: str, observations: np.ndarray, norm_obs: bool = True) -> None:
    """A run folder of an SB3 model, saved as agents.training saves it (model.zip, vecnormalize.pkl).

    The normaliser's statistics are those of the recorded observations, folded in as VecNormalize
    does during training; the actor's output layer is scaled up so that some actions reach the
    clip or the tanh's saturation.
    """
    kwargs = {"ppo": {"n_steps": 16, "batch_size": 64, "n_epochs": 1},
              "sac": {"buffer_size": 1024}, "td3": {"buffer_size": 1024}}[agent]  # fmt: skip
    net = {"net_arch": [32, 32], "activation": activation}
    env = EnvSettings(num_envs=4, norm_obs=norm_obs)
    settings = TrainSettings(env=env, agent=AgentSettings(name=agent, kwargs=kwargs, **net))
    _write_config(run, settings)
    # As agents.training: a VecNormalize that may scale only the rewards.
    venv = VecNormalize(VecMonitor(make_sb3_vec_env(ENV_ID, 4, seed=0)), norm_obs=norm_obs, gamma=0.99)
    if norm_obs:
        venv.obs_rms.update(observations.astype(np.float64))
    model = make_algorithm(settings.agent, venv, seed=0)
    head = model.policy.action_net if agent == "ppo" else model.policy.actor.mu
    head = head if isinstance(head, torch.nn.Linear) else head[-2]  # TD3's mu ends in its Tanh
    with torch.no_grad():
        # Raw observations reach 100 (ang_vel): their runs get smaller weights.
        head.weight.mul_({"ppo": 100.0, "sac": 5.0, "td3": 5.0}[agent] * (1.0 if norm_obs else 0.1))
    model.save(run / "model.zip")
    venv.save(str(run / "vecnormalize.pkl"))
    venv.close()


def _jax_run(run: Path, agent: str, activation: str, observations: np.ndarray, norm_obs: bool = True) -> None:
    """A run folder of a JAX agent, saved as agents.jax_training saves it (model.zip: spec, actor, statistics)."""
    import jax.numpy as jnp

    from agents.jax_policy import init_stats, save_policy, update_stats
    from agents.jax_training import make_learner

    settings = TrainSettings(env=EnvSettings(num_envs=4, norm_obs=norm_obs),
                             agent=AgentSettings(name=agent, net_arch=[32, 32], activation=activation))  # fmt: skip
    _write_config(run, settings)
    learner, env = make_learner(settings)
    env.close()
    spec = learner.spec(N_OBS)
    stats = update_stats(init_stats(N_OBS), jnp.asarray(observations))  # as the learner folds in each batch
    actor = spec.actor(out_scale=1.0 if norm_obs else 0.2).init(jax.random.key(1), jnp.zeros((1, N_OBS)))
    save_policy(run / "model.zip", spec, actor, stats, extra={"env_steps": 0})


#: (agent, activation, normalised observations): every exported activation, with and without a normaliser.
RUNS = [("ppo", "tanh", True), ("ppo", "silu", False), ("sac", "relu", True), ("td3", "elu", True),
        ("ppo_jax", "elu", True), ("ppo_jax", "relu", False), ("apg", "silu", True)]  # fmt: skip


@pytest.fixture(scope="module", params=RUNS, ids=[f"{a}-{act}{'' if n else '-raw'}" for a, act, n in RUNS])
def run(request, tmp_path_factory, observations):
    agent, activation, norm_obs = request.param
    path = tmp_path_factory.mktemp(agent) / "run"
    (_jax_run if agent in ("ppo_jax", "apg") else _sb3_run)(path, agent, activation, observations, norm_obs)
    return path


def _inputs(observations):
    """The recorded observations, then the same scaled far beyond the env's bounds (the export clips them)."""
    return np.concatenate([observations, 30.0 * observations[:100]]).astype(np.float32)


@pytest.fixture(scope="module")
def obs_space():
    """The flat observation space the SB3 adapter gives the policies."""
    env = make_sb3_vec_env(ENV_ID, 1)
    env.close()
    return env.observation_space


def _expected(run, inputs, obs_space):
    """The Python policy (agents.checkpoint.load_run_policy) on the inputs clipped to the env's bounds."""
    policy, _ = load_run_policy(str(run))
    return np.asarray(policy(np.clip(inputs, obs_space.low, obs_space.high)), np.float32)


@pytest.mark.integration
def test_c_file_compiles_and_matches_the_python_policy(run, observations, obs_space, tmp_path):
    if CC is None:
        pytest.skip("no system C compiler (cc) on PATH")
    source = export(str(run), "c", tmp_path / "policy.c")
    text = source.read_text()
    assert [line for line in text.splitlines() if line.startswith("#include")] == ["#include <math.h>"]
    assert re.search(r"obs\[3:6\] +difference_to_goal", text) and "[qx, qy, qz, qw]" in text and "50 Hz" in text
    (tmp_path / "main.c").write_text(MAIN_C % ((N_OBS,) * 4))
    exe = tmp_path / "policy"
    subprocess.run([CC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(exe),
                    str(tmp_path / "main.c"), str(source), "-lm"], check=True, capture_output=True)  # fmt: skip
    inputs = _inputs(observations)
    proc = subprocess.run([str(exe)], input=inputs.tobytes(), capture_output=True, check=True)
    actions = np.frombuffer(proc.stdout, np.float32).reshape(-1, 4)
    expected = _expected(run, inputs, obs_space)
    assert actions.shape == expected.shape == (1100, 4)
    assert np.abs(expected).max() > 0.5  # the comparison covers large actions, not only ones near zero
    np.testing.assert_allclose(actions, expected, rtol=0, atol=ATOL)


@pytest.mark.integration
def test_onnx_model_matches_the_python_policy(run, observations, obs_space, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    path = export(str(run), "onnx", tmp_path / "policy.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"] and [o.name for o in session.get_outputs()] == ["action"]
    inputs = _inputs(observations)
    (actions,) = session.run(["action"], {"obs": inputs})
    np.testing.assert_allclose(actions, _expected(run, inputs, obs_space), rtol=0, atol=ATOL)
    # one observation at a time, as on the drone
    (single,) = session.run(["action"], {"obs": inputs[:1]})
    np.testing.assert_allclose(single, actions[:1], rtol=0, atol=ATOL)


def test_contract_documents_the_action_scaling(tmp_path):
    """The attitude command the header promises is the one the env computes for the same action."""
    import gymnasium

    from agents.export import action_mapping
    from crazyflow_envs.actions import ActionScale, hover_thrust

    env = gymnasium.make_vec(ENV_ID, num_envs=1).unwrapped
    offset, slope = action_mapping(env)
    scale = ActionScale()
    np.testing.assert_allclose(np.diag(slope)[:3], [scale.max_tilt, scale.max_tilt, scale.max_yaw], rtol=1e-6)
    np.testing.assert_allclose(offset[:3], 0.0)
    params = env.sim.default_data.params
    assert offset[3] == pytest.approx(float(hover_thrust(params, env.cfg.dynamics).ravel()[0]))  # zero = hover
    assert slope[3, 3] > 0 and np.count_nonzero(slope) == 4  # each command entry follows one action entry
    env.close()


def test_layout_is_the_flattening_order_of_the_policy(tmp_path):
    """Each documented slice of the flat observation holds that entry of the env's Dict observation."""
    import gymnasium

    from agents.export import obs_layout
    from agents.vec_env import flatten_obs

    env = gymnasium.make_vec("DroneFigureEightTrajectory-v0", num_envs=3, n_samples=4).unwrapped
    obs, _ = env.reset(seed=0)
    keys = tuple(env.single_observation_space.spaces)  # what SB3VecEnv and the JAX agents flatten by
    layout = obs_layout(env, keys)
    flat = flatten_obs(obs, keys)
    assert [k for k, _, _ in layout] == ["ang_vel", "local_samples", "pos", "quat", "vel"]
    assert sum(size for _, _, size in layout) == flat.shape[1] == 25
    for key, start, size in layout:
        np.testing.assert_array_equal(flat[:, start : start + size], obs[key].reshape(3, -1))
    with pytest.raises(ValueError, match="does not have"):
        obs_layout(env, ("pos", "goal"))
    env.close()


def test_cli_writes_the_file_and_reports_bad_input_in_one_line(tmp_path, capsys, observations):
    run = tmp_path / "run"
    _jax_run(run, "ppo_jax", "tanh", observations)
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


def test_non_finite_weights_are_refused():
    from agents.export_formats import Dense, ExportedPolicy

    w = np.ones((2, 4), np.float32)
    w[0, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        ExportedPolicy((Dense(w, np.zeros(4, np.float32), None),), True, -np.ones(2), np.ones(2), None, None, 0.0, ())
