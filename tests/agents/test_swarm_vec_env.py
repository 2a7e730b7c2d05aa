"""SB3 adapter of the swarm: one entry per (world, drone), masked dead drones, seeds, truncation."""

from __future__ import annotations

import numpy as np
import pytest

from agents.swarm_vec_env import SwarmSB3VecEnv, evaluate_swarm, make_swarm_sb3_vec_env
from crazyflow_envs.swarm import BatchedSwarmEnv

pytestmark = pytest.mark.integration

KW = {"n_drones": 3, "max_episode_time": 0.2, "start_speed": (0.0, 0.0)}  # 10 steps per episode


def crash(venv: SwarmSB3VecEnv, world: int, drone: int) -> None:
    """Put a drone on the floor so that it terminates at the next step."""
    s = venv.env.state
    pos = s.sim.states.pos.at[world, drone, 2].set(0.01)
    venv.env.state = s.replace(sim=s.sim.replace(states=s.sim.states.replace(pos=pos)))


def test_entries_shapes_and_time_limit_contract():
    venv = make_swarm_sb3_vec_env(2, seed=0, **KW)
    assert venv.num_envs == 6 and venv.observation_space.shape == (46,)
    obs = venv.reset()
    assert obs.shape == (6, 46) and obs.dtype == np.float32
    zero = np.zeros((6, 4), np.float32)
    for _ in range(9):
        obs, reward, dones, infos = venv.step(zero)
        assert not dones.any() and reward.shape == (6,) and all(not i["masked"] for i in infos)
    last = obs
    obs, reward, dones, infos = venv.step(zero)
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (46,)
        assert not np.array_equal(info["terminal_observation"], obs[i])  # obs is the next episode's first
    assert np.all(np.abs(np.stack([i["terminal_observation"] for i in infos]) - last) < 0.5)


def test_dead_drone_is_masked_until_its_world_ends():
    venv = make_swarm_sb3_vec_env(2, seed=1, **KW)
    venv.reset()
    zero = np.zeros((6, 4), np.float32)
    crash(venv, world=1, drone=2)  # entry 5
    obs, reward, dones, infos = venv.step(zero)
    assert dones.tolist() == [False] * 5 + [True]
    assert infos[5]["TimeLimit.truncated"] is False and np.any(infos[5]["terminal_observation"] != 0)
    assert reward[5] < -10  # the collision penalty
    assert not venv.alive[5] and venv.alive[:5].all()
    for _ in range(8):
        obs, reward, dones, infos = venv.step(np.ones((6, 4), np.float32))  # its action is ignored
        assert infos[5]["masked"] and not dones[5] and reward[5] == 0 and np.all(obs[5] == 0)
        assert not any(i["masked"] for i in infos[:5])
    obs, reward, dones, infos = venv.step(zero)
    assert dones.all()  # the world ended: the padding entry is done too, with a zero terminal observation
    assert infos[5]["TimeLimit.truncated"] is False and np.all(infos[5]["terminal_observation"] == 0)
    assert infos[4]["TimeLimit.truncated"] is True
    assert venv.alive.all() and np.any(obs[5] != 0)  # back in the next episode


def test_seeds_reproduce_and_differ():
    def first_obs(seed):
        venv = make_swarm_sb3_vec_env(2, seed=seed, **KW)
        obs = [venv.reset()]
        rng = np.random.default_rng(0)
        for _ in range(12):
            obs.append(venv.step(rng.uniform(-1, 1, (6, 4)))[0])
        venv.close()
        return np.stack(obs)

    a, b, c = first_obs(7), first_obs(7), first_obs(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], c[0])


def test_adapter_rejects_bad_input():
    with pytest.raises(ValueError, match="autoreset"):
        SwarmSB3VecEnv(BatchedSwarmEnv(1, 2, autoreset=False))
    with pytest.raises(ValueError, match="autoreset"):
        make_swarm_sb3_vec_env(1, autoreset=False)
    venv = make_swarm_sb3_vec_env(1, seed=0, **KW)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="shape"):
        venv.step_async(np.zeros((2, 4)))


def test_evaluate_swarm_counts_collisions():
    kw = KW | {"max_episode_time": 0.7}  # long enough to fall 1.2 m
    hover = evaluate_swarm(lambda o: np.zeros((len(o), 4)), 3, seed=0, env_kwargs=kw)
    assert hover["collisions_per_episode"] == 0 and hover["episodes"] == 3
    dive = evaluate_swarm(lambda o: np.tile([0.0, 0.0, 0.0, -1.0], (len(o), 1)), 3, seed=0, env_kwargs=kw)
    assert dive["collisions_per_episode"] == 3 and dive["success_rate"] == 0  # every drone hits the floor
    assert evaluate_swarm(lambda o: np.zeros((len(o), 4)), 3, seed=0, env_kwargs=kw) == hover


def test_ppo_trains_on_the_adapter():
    from stable_baselines3 import PPO

    venv = make_swarm_sb3_vec_env(2, seed=0, **KW)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=96)
    assert model.num_timesteps >= 96
    obs = venv.reset()
    assert np.all(np.isfinite(model.predict(obs, deterministic=True)[0]))


@pytest.mark.parametrize("args", [["run_dir=/nonexistent"], ["run_dir=/nonexistent", "checkpoint=/no/such.zip"], []])
def test_swarm_evaluation_cli_bad_input_is_one_line(args):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "agents.swarm_vec_env", *args], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith(("error:", "usage:"))
