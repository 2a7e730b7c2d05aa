"""Packed outputs: one host copy per dtype must hand back exactly what the unpacked step returns."""

from __future__ import annotations

import functools

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import crazyflow_envs  # noqa: F401
from crazyflow_envs import transfer
from crazyflow_envs.swarm import BatchedSwarmEnv


def test_pack_unpack_round_trip_keeps_values_shapes_and_dtypes():
    n = 5
    rng = np.random.default_rng(0)
    tree = {
        "a": rng.normal(size=(n, 3)).astype(np.float32), "b": rng.normal(size=n).astype(np.float32),
        "flag": rng.random(n) > 0.5, "idx": rng.integers(0, 9, (n, 2, 2)).astype(np.int32),
        "nested": ({"c": rng.normal(size=(n, 1)).astype(np.float32)},),
    }  # fmt: skip
    layout = transfer.layout_of(tree, n)
    assert len(layout.dtypes) == 3  # float32, bool, int32: three copies instead of five
    buffers = jax.jit(lambda t: transfer.pack(layout, t))(jax.tree.map(jnp.asarray, tree))
    out = transfer.unpack(layout, jax.device_get(buffers))
    assert jax.tree.structure(out) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(out), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="leading dimension"):
        transfer.layout_of({"scalar": jnp.zeros(())}, n)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_numpy_outputs_equal_the_jax_outputs(mode):
    kw = {"num_envs": 6, "autoreset_mode": mode, "max_episode_time": 0.2}  # episodes end within the run
    numpy_env = gymnasium.make_vec("DroneReachPos-v0", **kw)
    jax_env = gymnasium.make_vec("DroneReachPos-v0", jax_outputs=True, **kw)
    numpy_env.reset(seed=3)
    jax_env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(15):
        a = rng.uniform(-1, 1, (6, 4)).astype(np.float32)
        ours, ref = numpy_env.step(a), jax.device_get(jax_env.step(a))
        assert jax.tree.structure(ours) == jax.tree.structure(ref)
        for x, y in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
            assert isinstance(x, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)


def test_swarm_numpy_outputs_equal_the_unpacked_step():
    from crazyflow_envs.swarm import core

    env = BatchedSwarmEnv(3, 4)
    env.reset(seed=0)
    state = env.state
    a = np.random.default_rng(2).uniform(-1, 1, (3, 4, 4)).astype(np.float32)
    unpacked = jax.jit(functools.partial(core.step, env.cfg))
    ref = jax.device_get(unpacked(state, env.sim.default_data, jnp.asarray(a))[1])
    ours = env.step(a)
    assert jax.tree.structure(ours) == jax.tree.structure(ref)
    for x, y in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
