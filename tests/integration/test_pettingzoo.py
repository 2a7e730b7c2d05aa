"""PettingZoo's own test suite on the swarm: the AEC `api_test`, `max_cycles_test` and `render_test`.

`parallel_api_test` and `parallel_seed_test` already run in tests/envs/test_swarm.py and
tests/envs/test_conventions.py.
"""

from __future__ import annotations

import os
import types

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

from crazyflow_envs import swarm

pytestmark = pytest.mark.integration

SMALL = {"n_drones": 3, "max_cycles": 30}


def test_aec_api_test_through_parallel_to_aec():
    """The AEC view PettingZoo builds from our ParallelEnv passes its API test."""
    api_test(parallel_to_aec(swarm.parallel_env(**SMALL)), num_cycles=40)


def test_max_cycles_test_in_both_apis():
    """`max_cycles=4` ends the episode after exactly 4 parallel steps, and after 4 turns per agent in AEC."""
    mod = types.SimpleNamespace(
        parallel_env=lambda **kw: swarm.parallel_env(n_drones=3, **kw),
        env=lambda **kw: parallel_to_aec(swarm.parallel_env(n_drones=3, **kw)),
    )
    max_cycles_test(mod)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def test_render_test():
    """PettingZoo's render_test walks every render mode; without a display "human" cannot open a window."""
    modes = swarm.SwarmEnv.metadata["render_modes"] if _has_display() else ["rgb_array"]
    try:
        swarm.parallel_env(n_drones=2, render_mode="rgb_array").render()
    except Exception as e:  # noqa: BLE001 - no OpenGL context at all (no EGL/OSMesa)
        pytest.skip(f"MuJoCo cannot render here ({type(e).__name__}: {e})")

    def env_fn(render_mode=None):
        env = parallel_to_aec(swarm.parallel_env(n_drones=2, render_mode=render_mode))
        env.metadata = {**env.metadata, "render_modes": modes}
        return env

    frames = []
    render_test(env_fn, custom_tests={"rgb_array": lambda img: frames.append(img) or True})
    assert len(frames) == 5 and not all(np.array_equal(frames[0], f) for f in frames[1:])  # the drones moved
