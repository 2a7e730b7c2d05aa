"""`import sim` splits the CPU into one JAX device per core, and large sims use them all.

Each case runs in a fresh interpreter: the split must happen before JAX starts its CPU backend.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, **env_vars: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "CRAZYFLOW_CPU_DEVICES")}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", **env_vars)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True,
                          env=env, timeout=600)  # fmt: skip


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def test_one_cpu_device_per_core_by_default():
    proc = _run("import sim, jax; print('devices', len(jax.devices('cpu')))")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"devices {_cores()}" in proc.stdout


SHARDED = """
    import jax, numpy as np
    from sim import Sim
    assert len(jax.devices("cpu")) == 3, jax.devices()
    big = Sim(n_worlds=1536, control="attitude")
    assert len(big.devices) == 3 and len(big.data.states.pos.sharding.device_set) == 3
    assert len(Sim(n_worlds=1000).devices) == 1  # 1000 worlds do not split over 3 devices
    assert len(Sim(n_worlds=30).devices) == 1  # too small to gain
    one = Sim(n_worlds=1536, control="attitude", devices=1)
    cmd = np.tile(np.array([0.05, -0.02, 0.1, 0.35], np.float32), (1536, 1, 1))
    for sim in (big, one):
        sim.attitude_control(cmd)
        sim.step(25)
    for a, b in zip(jax.tree.leaves(big.data.states), jax.tree.leaves(one.data.states)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    print("sharded ok")
"""


def test_large_sims_spread_over_the_devices_with_the_same_trajectories():
    proc = _run(SHARDED, CRAZYFLOW_CPU_DEVICES="3")
    assert proc.returncode == 0 and "sharded ok" in proc.stdout, proc.stderr[-3000:]


GATED_AND_SHARDED = """
    import jax, numpy as np
    from sim import Sim
    cmd = np.tile(np.array([0.2, -0.1, 1.2, 0, 0, 0, 0, 0, 0, 0.3, 0, 0, 0], np.float32), (1024, 1, 1))
    sims = [Sim(n_worlds=1024, control="state", devices=d) for d in (2, 1)]
    hlo = sims[0]._step.lower(sims[0].data, n_steps=10).compile().as_text()
    assert "all-reduce" not in hlo, "a sharded step must not talk between devices"
    for sim in sims:
        sim.state_control(cmd)
        for _ in range(300):  # hundreds of calls in flight: where the gated step used to deadlock
            sim.step(10)
    # Gated (one device) and ungated (two) are separately compiled programs: the same to rounding
    # (the drones hover at the setpoint after 60 s: velocities ~1e-5 m/s differ in their last digits).
    for a, b in zip(jax.tree.leaves(sims[0].data.states), jax.tree.leaves(sims[1].data.states)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)
    # An env split over both devices: its autoreset does not count the reset worlds across them.
    import gymnasium, crazyflow_envs
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=512, control="state", devices=2, freq=100)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    ends = sum(int(np.sum(out[2] | out[3])) for out in (env.step(rng.uniform(-1, 1, (512, 4))) for _ in range(300)))
    assert ends > 0 and env.unwrapped.sim.data.states.pos.sharding.num_devices == 2
    print("gated ok")
"""


def test_sharded_sims_run_controllers_ungated_with_the_same_trajectories():
    """The 100 Hz state controller's gate ("any world due?") would be an all-reduce between devices."""
    proc = _run(GATED_AND_SHARDED, CRAZYFLOW_CPU_DEVICES="2")
    assert proc.returncode == 0 and "gated ok" in proc.stdout, proc.stderr[-3000:]


@pytest.mark.parametrize(
    "env_vars,script,expected",
    [
        ({"CRAZYFLOW_CPU_DEVICES": "1"}, "import sim, jax; print('devices', len(jax.devices()))", "devices 1"),
        (  # the user's own XLA flag wins
            {"CRAZYFLOW_CPU_DEVICES": "3", "XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
            "import sim, jax; print('devices', len(jax.devices()))",
            "devices 2",
        ),
        (  # JAX started before `import sim`: nothing to split, no error
            {"CRAZYFLOW_CPU_DEVICES": "3"},
            "import jax; jax.numpy.zeros(1).block_until_ready(); import sim; print('devices', len(jax.devices()))",
            "devices 1",
        ),
    ],
)
def test_the_split_can_be_turned_off_or_overridden(env_vars, script, expected):
    proc = _run(script, **env_vars)
    assert proc.returncode == 0 and expected in proc.stdout, proc.stderr[-2000:]


def test_a_bad_device_count_is_a_clear_error():
    proc = _run("import sim", CRAZYFLOW_CPU_DEVICES="zero")
    assert proc.returncode != 0
    assert "CRAZYFLOW_CPU_DEVICES must be a positive integer, got 'zero'" in proc.stderr


@pytest.mark.parametrize(
    "n_worlds,n_drones,expected",
    [(1, 1, 1), (256, 1, 1), (1000, 1, 1), (1024, 1, 2), (1536, 1, 3), (4096, 1, 8), (2**20, 1, 16), (64, 8, 1),
     (64, 16, 2), (1023, 1, 1)],
)  # fmt: skip
def test_auto_devices_keeps_shards_of_at_least_512_drones(n_worlds, n_drones, expected):
    from sim.sharding import auto_devices

    sixteen = [f"cpu:{i}" for i in range(16)]  # stand-ins: only the count matters
    assert len(auto_devices(sixteen, "cpu", n_worlds, n_drones)) == expected
    assert len(auto_devices(sixteen, "gpu", n_worlds, n_drones)) == 1  # several GPUs only when asked
