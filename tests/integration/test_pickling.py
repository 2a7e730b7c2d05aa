"""Every registered env survives a cloudpickle round trip (how SuperSuit, multiprocessing and Ray copy envs).

tests/envs/test_conventions.py covers DroneReachPos-v0 in each form (single, vector in both
autoreset modes, swarm); here every other id, as a vector env.
"""

from __future__ import annotations

import cloudpickle
import gymnasium
import jax
import numpy as np
import pytest

import crazyflow_envs

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("env_id", [i for i in crazyflow_envs.ENV_IDS if i != "DroneReachPos-v0"])
def test_cloudpickle_copy_gives_the_same_next_observation(env_id):
    env = gymnasium.make_vec(env_id, num_envs=2)
    env.reset(seed=11)
    action = np.full((2, *env.single_action_space.shape), 0.3, np.float32)
    env.step(action)
    copy = cloudpickle.loads(cloudpickle.dumps(env))
    for _ in range(2):
        jax.tree.map(np.testing.assert_array_equal, env.step(action)[0], copy.step(action)[0])
    jax.tree.map(np.testing.assert_array_equal, env.reset(seed=5)[0], copy.reset(seed=5)[0])
    copy.close()
    env.close()
