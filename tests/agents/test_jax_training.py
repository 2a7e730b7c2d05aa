"""JAX-native agents: tiny runs improve and are deterministic, sim gradients stay finite, checkpoints load."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import crazyflow_envs  # noqa: F401
from agents.apg import APGConfig, make_apg
from agents.jax_policy import (
    PolicySpec,
    deterministic_action,
    init_stats,
    load_jax_policy,
    save_policy,
    update_stats,
)
from agents.ppo_jax import PPOConfig, make_ppo
from crazyflow_envs import core
from crazyflow_envs.policies import flatten_obs

ROOT = Path(__file__).resolve().parents[2]
N_ENVS = 16
#: The horizon the APG recipe differentiates through (configs/agent/apg.yaml).
APG_HORIZON = yaml.safe_load((ROOT / "configs" / "agent" / "apg.yaml").read_text())["kwargs"]["horizon"]
HOVER = {"goal_min": [0.0, 0.0, 1.0], "goal_max": [0.0, 0.0, 1.0]}


def _env(seed=0, n_envs=N_ENVS, **kwargs):
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=n_envs, autoreset_mode="SameStep", **kwargs).unwrapped
    env.reset(seed=seed)
    return env


def _keys(env):
    return tuple(env.single_observation_space.spaces)


@functools.cache
def _ppo():
    env = _env(n_envs=64)  # PPO needs a few more samples than APG before its deterministic policy improves
    ppo = make_ppo(PPOConfig(n_steps=32, n_epochs=4, n_minibatches=4, learning_rate=3e-3), env.cfg, _keys(env), 64)
    return ppo, env, jax.jit(ppo.init), jax.jit(ppo.iteration)


@functools.cache
def _apg():
    env = _env()
    apg = make_apg(APGConfig(horizon=APG_HORIZON, learning_rate=3e-3), env.cfg, _keys(env), N_ENVS)
    return apg, env, jax.jit(apg.init), jax.jit(apg.iteration)


def _train(maker, n_iters, seed=0):
    learner, env, init, iteration = maker()
    state = init(jax.random.key(seed), env.state)
    metrics = []
    for _ in range(n_iters):
        state, m = iteration(state, env.sim.default_data)
        metrics.append(jax.device_get(m))
    return learner, state, metrics


@functools.partial(jax.jit, static_argnums=(0, 1, 5))
def _policy_return(spec, env_cfg, actor, stats, env_state, horizon):
    """Summed reward of the deterministic policy over `horizon` steps from `env_state` (no resets)."""

    def body(carry, _):
        state, alive = carry
        action = deterministic_action(spec, actor, stats, flatten_obs(core.observe(env_cfg, state), spec.obs_keys))
        stepped, out = core.evaluate(env_cfg, state, core.physics_step(env_cfg, state, action), action)
        return (stepped, alive & ~(out["terminated"] | out["truncated"])), jnp.where(alive, out["reward"], 0.0)

    _, rewards = jax.lax.scan(body, (env_state, jnp.ones(env_state.steps.shape, bool)), length=horizon)
    return jnp.mean(jnp.sum(rewards, axis=0))


def _return_of(learner, state, env_state):
    spec = learner.spec(state.obs_stats.mean.shape[0])
    return float(_policy_return(spec, learner.env_cfg, *learner.actor_params(state), env_state, 100))


@pytest.mark.slow
@pytest.mark.parametrize("maker, n_iters", [(_ppo, 40), (_apg, 25)], ids=["ppo_jax", "apg"])
def test_tiny_jitted_run_improves_the_return(maker, n_iters):
    learner, env, init, _ = maker()
    start = env.state  # fixed start states of the evaluation: the training env's first reset
    before = _return_of(learner, init(jax.random.key(0), start), start)
    _, state, _ = _train(maker, n_iters)
    after = _return_of(learner, state, start)
    assert after > before + 0.5 * abs(before), (before, after)


@pytest.mark.slow
@pytest.mark.parametrize("maker", [_ppo, _apg], ids=["ppo_jax", "apg"])
def test_same_seed_same_parameters_other_seed_differs(maker):
    _, a, _ = _train(maker, 3, seed=1)
    _, b, _ = _train(maker, 3, seed=1)
    _, c, _ = _train(maker, 3, seed=2)
    leaves_a, leaves_b, leaves_c = (jax.tree.leaves(s.params) for s in (a, b, c))
    for x, y in zip(leaves_a, leaves_b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert any(not np.array_equal(np.asarray(x), np.asarray(z)) for x, z in zip(leaves_a, leaves_c, strict=True))


@pytest.mark.slow
@pytest.mark.parametrize("ranges", [{}, HOVER], ids=["reach_pos", "hover"])
def test_gradients_through_the_sim_are_finite_over_the_horizon(ranges):
    env = _env(seed=3, **ranges)
    apg = make_apg(APGConfig(horizon=APG_HORIZON), env.cfg, _keys(env), N_ENVS)
    state = jax.jit(apg.init)(jax.random.key(0), env.state)
    grad_fn = jax.jit(jax.grad(lambda p: apg.unroll(p, state.obs_stats, state.env, state.key)[0]))
    grads = jax.tree.leaves(grad_fn(state.params))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    norm = float(jnp.sqrt(sum(jnp.sum(g**2) for g in grads)))
    assert norm > 0.0, "the reward does not depend on the policy through the sim"


def test_running_stats_match_numpy():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 5)).astype(np.float32) for n in (7, 64, 1)]
    stats = init_stats(5)
    for b in batches:
        stats = update_stats(stats, jnp.asarray(b))
    data = np.concatenate(batches)
    np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(stats.var, data.var(0), rtol=1e-3, atol=1e-4)


def test_gae_scan_matches_a_plain_loop():
    cfg = PPOConfig(gamma=0.9, gae_lambda=0.8)
    ppo = _bare_ppo(cfg)
    rng = np.random.default_rng(1)
    t, w = 6, 3
    batch = {"reward": rng.normal(size=(t, w)), "value": rng.normal(size=(t, w)), "done": rng.random((t, w)) < 0.3}
    last = rng.normal(size=w)
    adv, ret = ppo._gae({k: jnp.asarray(v, jnp.float32) for k, v in batch.items()}, jnp.asarray(last, jnp.float32))
    expected, gae, next_v = np.zeros((t, w)), np.zeros(w), last
    for i in reversed(range(t)):
        nd = 1.0 - batch["done"][i]
        delta = batch["reward"][i] + cfg.gamma * next_v * nd - batch["value"][i]
        gae = delta + cfg.gamma * cfg.gae_lambda * nd * gae
        expected[i], next_v = gae, batch["value"][i]
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, expected + batch["value"], rtol=1e-5, atol=1e-5)


def _bare_ppo(cfg):
    from agents.ppo_jax import PPO

    return PPO(cfg, env_cfg=None, obs_keys=(), n_envs=1)


@pytest.mark.parametrize("squash", [False, True])
def test_checkpoint_round_trip_acts_like_the_saved_policy(tmp_path, squash):
    spec = PolicySpec("apg" if squash else "ppo_jax", ("a", "b"), 6, (8, 8), "tanh", squash, True)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, 6)).astype(np.float32)
    actor = spec.actor(out_scale=5.0).init(jax.random.key(0), jnp.asarray(obs[:1]))
    stats = update_stats(init_stats(6), jnp.asarray(rng.normal(1.0, 3.0, size=(32, 6)), jnp.float32))
    path = tmp_path / "checkpoints" / "model_100_steps.zip"
    save_policy(path, spec, actor, stats, extra={"env_steps": 100})
    policy = load_jax_policy(path)
    expected = np.asarray(deterministic_action(spec, actor, stats, jnp.asarray(obs)))
    np.testing.assert_allclose(policy(obs), expected, rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(policy(obs)) <= 1.0)
    with pytest.raises(ValueError, match="shape"):
        policy(obs[:, :4])


def test_corrupt_or_foreign_checkpoint_gives_clear_error(tmp_path):
    from agents.checkpoint import load_run_policy

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("env: {id: DroneReachPos-v0}\nagent: {name: ppo_jax}\n")
    (run / "checkpoints" / "model_100_steps.zip").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="could not be loaded"):
        load_run_policy(str(run))


def test_unknown_kwargs_and_bad_settings_fail_before_any_env():
    from agents.config import AgentSettings, TrainSettings
    from agents.jax_training import learner_config, train_jax

    with pytest.raises(ValueError, match="n_stepz"):
        learner_config(TrainSettings(agent=AgentSettings(name="ppo_jax", kwargs={"n_stepz": 3})))
    with pytest.raises(ValueError, match="horizon"):
        learner_config(TrainSettings(agent=AgentSettings(name="apg", kwargs={"horizonn": 3})))
    cfg = learner_config(TrainSettings(agent=AgentSettings(name="apg", learning_rate=0.02, kwargs={"horizon": 7})))
    assert cfg.horizon == 7 and cfg.learning_rate == 0.02
    with pytest.raises(ValueError, match="does not exist"):
        train_jax(TrainSettings(agent=AgentSettings(name="ppo_jax"), resume="/some/run"), Path("/nonexistent"))


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize("agent, extra", [("ppo_jax", ["agent.kwargs.n_steps=16", "agent.kwargs.n_epochs=1"]),
                                          ("apg", ["agent.kwargs.horizon=8"])])  # fmt: skip
def test_train_py_writes_the_sb3_run_layout(tmp_path, agent, extra):
    run = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), f"agent={agent}", f"hydra.run.dir={run}", "record=false",
           "env.num_envs=16", "agent.total_timesteps=512", "eval_episodes=8", "eval_every=256",
           "checkpoint_every=256", *extra]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert {"success_rate", "mean_return", "env_steps", "wall_s", "seed", "env", "agent"} <= set(summary)
    assert summary["agent"] == agent and summary["env_steps"] >= 512
    for name in ("model.zip", "best_model.zip", "config.yaml", "learning_curve.png", "evaluations.json"):
        assert (run / name).exists(), name
    assert list((run / "tb").rglob("events.out.tfevents*"))  # the same TensorBoard layout as SB3's
    assert len(json.loads((run / "evaluations.json").read_text())) >= 2
    ckpts = sorted((run / "checkpoints").glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    assert ckpts and ckpts[-1].name == f"model_{summary['env_steps']}_steps.zip"  # the newest is the final policy

    from agents.checkpoint import load_run_policy

    policy, settings = load_run_policy(str(run))
    assert settings["agent"]["name"] == agent
    obs = np.random.default_rng(0).normal(size=(5, 16)).astype(np.float32)
    assert policy(obs).shape == (5, 4)
    proc = subprocess.run([sys.executable, "-m", "agents.evaluate", f"run_dir={run}", "episodes=4"],
                          capture_output=True, text=True, cwd=ROOT, timeout=600, env=env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["episodes"] == 4


@pytest.mark.parametrize("rollout", ["training", "policy"])
def test_device_evaluation_matches_the_host_evaluation(rollout):
    """Both device rollouts (PPO's training rollout, deterministic; the policy scan) replay the host's episodes."""
    from agents.device_eval import make_device_evaluator, policy_rollout
    from agents.evaluate import evaluate_policy
    from agents.jax_policy import make_numpy_policy

    ppo, env, init, iteration = _ppo()
    state = init(jax.random.key(0), env.state)
    for _ in range(3):  # a policy that is neither zero nor trained
        state, _ = iteration(state, env.sim.default_data)
    spec = ppo.spec(int(sum(s.shape[0] for s in env.single_observation_space.spaces.values())))
    params = ppo.actor_params(state)
    device_rollout = ppo.programs()[1] if rollout == "training" else policy_rollout(spec, ppo.actor_params, env.cfg)
    on_device = make_device_evaluator(device_rollout, spec.obs_keys, "DroneReachPos-v0", 32, seed=5)
    on_host = evaluate_policy(make_numpy_policy(spec, *params), "DroneReachPos-v0", 32, seed=5)
    result = on_device(state)
    assert result["episodes"] == on_host["episodes"] == 32
    assert result["success_rate"] == on_host["success_rate"]
    assert result["mean_length"] == pytest.approx(on_host["mean_length"])
    assert result["mean_return"] == pytest.approx(on_host["mean_return"], rel=1e-4)
    assert on_device(state) == result  # every call replays the same episodes


@pytest.mark.integration
@pytest.mark.parametrize("agent, kwargs", [("ppo_jax", {"n_steps": 16, "n_epochs": 1}), ("apg", {"horizon": 8})])
def test_resumed_run_continues_exactly_like_an_uninterrupted_one(tmp_path, agent, kwargs):
    from agents.config import AgentSettings, EnvSettings, TrainSettings
    from agents.jax_training import train_jax

    def settings(total, resume=None):
        return TrainSettings(
            env=EnvSettings(num_envs=16), agent=AgentSettings(name=agent, total_timesteps=total, kwargs=kwargs),
            eval_every=10**9, eval_episodes=8, checkpoint_every=1, record=False, resume=resume,
        )  # fmt: skip

    whole = train_jax(settings(3 * 16 * 16), tmp_path / "whole")
    folder = tmp_path / "whole" / "checkpoints"
    ckpts = sorted(folder.glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    first = ckpts[0]  # after one iteration
    resumed = train_jax(settings(3 * 16 * 16, resume=str(first)), tmp_path / "resumed")
    assert resumed["env_steps"] == whole["env_steps"] and resumed["resumed_from"] == str(first)
    obs = np.random.default_rng(0).normal(size=(7, 16)).astype(np.float32)
    a = load_jax_policy(tmp_path / "whole" / "model.zip")(obs)
    b = load_jax_policy(tmp_path / "resumed" / "model.zip")(obs)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="another configuration"):
        other = settings(3 * 16 * 16, resume=str(first))
        other.env.num_envs = 8
        train_jax(other, tmp_path / "other")
