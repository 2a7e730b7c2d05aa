"""Sharding the world axis over devices: same trajectories, state stays sharded, clear errors.

The CPU is split into 4 devices in a subprocess (`--xla_force_host_platform_device_count=4`
must be set before JAX starts, so it cannot run in the test process itself).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run_on_4_devices(script: str, marker: str) -> None:
    """Run `script` in a fresh interpreter whose CPU is split into 4 devices; it prints `marker` on success."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", PYTHONPATH=str(ROOT),
               JAX_PLATFORMS="cpu")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0 and marker in proc.stdout, proc.stderr[-3000:]


SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from jax.sharding import NamedSharding
    from sim import Sim
    from sim.randomize import randomize_mass
    assert len(jax.devices()) == 4, jax.devices()

    def run(devices):
        sim = Sim(n_worlds=8, n_drones=2, control="state", devices=devices, rng_key=3)
        sim.reset_pipeline["mass"] = randomize_mass(0.8, 1.2)
        sim.build_reset_fn()
        sim.reset()
        cmd = np.zeros((8, 2, 13), np.float32)
        cmd[..., 2] = np.linspace(0.2, 1.0, 8)[:, None]
        sim.state_control(cmd)
        sim.step(50)
        sim.reset(np.array([True, False] * 4))
        sim.step(20)
        return sim

    one, four = run(None), run(4)
    for a, b in zip(jax.tree.leaves(one.data.states), jax.tree.leaves(four.data.states)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    for leaf in (four.data.states.pos, four.data.params.mass, four.data.controls.state.cmd):
        assert isinstance(leaf.sharding, NamedSharding), leaf.sharding
        assert len(leaf.sharding.device_set) == 4
        assert leaf.addressable_shards[0].data.shape[0] == 2  # 8 worlds / 4 devices
    # No step gathers the whole state on one device: the compiled step has no all-gather.
    hlo = four._step.lower(four.data, n_steps=5).compile().as_text()
    assert "all-gather" not in hlo, "the step gathers state across devices"
    try:
        Sim(n_worlds=6, devices=4)
    except ValueError as e:
        assert "divide evenly" in str(e)
    else:
        raise AssertionError("6 worlds over 4 devices must fail")
    print("SHARDING-OK")
    """
)


@pytest.mark.integration
def test_sharded_run_matches_one_device_and_stays_sharded():
    _run_on_4_devices(SCRIPT, "SHARDING-OK")


def test_bad_devices_argument():
    from sim import ConfigError, Sim

    with pytest.raises(ConfigError, match="devices"):
        Sim(devices=0)
    with pytest.raises(ConfigError, match="devices"):
        Sim(devices=["cpu"])
    with pytest.raises(ConfigError, match="devices"):
        Sim(devices=True)


ENV_SCRIPT = textwrap.dedent(
    """
    import gymnasium, jax, numpy as np
    import crazyflow_envs
    def run(devices):
        env = gymnasium.make_vec("DroneReachPos-v0", num_envs=8, devices=devices, max_episode_time=0.2)
        obs, _ = env.reset(seed=1)
        rng = np.random.default_rng(0)
        out = [env.step(rng.uniform(-1, 1, (8, 4)).astype(np.float32))[0] for _ in range(15)]
        return env, out
    env1, a = run(None)
    env4, b = run(4)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_allclose(x[k], y[k], rtol=1e-5, atol=1e-5)
    assert len(env4.unwrapped.state.sim.states.pos.sharding.device_set) == 4
    print("ENV-SHARDING-OK")
    """
)


@pytest.mark.integration
def test_sharded_env_matches_one_device():
    _run_on_4_devices(ENV_SCRIPT, "ENV-SHARDING-OK")


SWARM_SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from crazyflow_envs.swarm import BatchedSwarmEnv
    def run(devices):
        env = BatchedSwarmEnv(num_worlds=4, n_drones=3, devices=devices, seed=2)
        obs = env.reset(seed=2)[0]
        rng = np.random.default_rng(0)
        out = [env.step(rng.uniform(-1, 1, (4, 3, 4)).astype(np.float32))[0] for _ in range(10)]
        return env, out
    env1, a = run(None)
    env4, b = run(4)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-5)
    assert len(env4.sim.data.states.pos.sharding.device_set) == 4
    print("SWARM-SHARDING-OK")
    """
)


@pytest.mark.integration
def test_sharded_swarm_matches_one_device():
    _run_on_4_devices(SWARM_SCRIPT, "SWARM-SHARDING-OK")
