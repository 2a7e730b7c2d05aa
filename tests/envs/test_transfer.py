"""Packed outputs: one host copy per dtype must hand back exactly what the unpacked step returns."""

from __future__ import annotations

import functools

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import crazyflow_envs  # noqa: F401
from crazyflow_envs.swarm import BatchedSwarmEnv
from crazyflow_envs.vector_info import per_env_lists
from sim import packing


def test_pack_unpack_round_trip_keeps_values_shapes_and_dtypes():
    n = 5
    rng = np.random.default_rng(0)
    tree = {
        "a": rng.normal(size=(n, 3)).astype(np.float32), "b": rng.normal(size=n).astype(np.float32),
        "flag": rng.random(n) > 0.5, "idx": rng.integers(0, 9, (n, 2, 2)).astype(np.int32),
        "nested": ({"c": rng.normal(size=(n, 1)).astype(np.float32)},),
    }  # fmt: skip
    layout = packing.layout_of(tree, n)
    assert len(layout.dtypes) == 3  # float32, bool, int32: three copies instead of five
    buffers = jax.jit(lambda t: packing.pack(layout, t))(jax.tree.map(jnp.asarray, tree))
    out = packing.unpack(layout, jax.device_get(buffers))
    assert jax.tree.structure(out) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(out), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="leading dimension"):
        packing.layout_of({"scalar": jnp.zeros(())}, n)


# 320 envs: the packed state and the compact autoreset (a few worlds resampled) both take part.
@pytest.mark.parametrize("n", [6, 320])
@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_numpy_outputs_equal_the_jax_outputs(mode, n):
    # At 320 envs a few worlds cut their thrust and hit the floor at scattered steps (their start
    # heights differ), and truncation at step 50 ends all the others at once.
    steps, episode_time = (15, 0.2) if n == 6 else (60, 1.0)
    kw = {"num_envs": n, "autoreset_mode": mode, "max_episode_time": episode_time}
    numpy_env = gymnasium.make_vec("DroneReachPos-v0", **kw)
    jax_env = gymnasium.make_vec("DroneReachPos-v0", jax_outputs=True, **kw)
    numpy_env.reset(seed=3)
    jax_env.reset(seed=3)
    rng = np.random.default_rng(1)
    falling = np.arange(n) % 20 == 0
    ended = []
    for _ in range(steps):
        a = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        a[falling, 3] = -1.0
        ours, ref = per_env_lists(numpy_env.step(a)), jax.device_get(per_env_lists(jax_env.step(a)))
        if "final_info" in ref[4] and "final_info" not in ours[4]:  # as SyncVectorEnv: no final_* unless an env ended
            assert not (ours[2] | ours[3]).any()
            ref = (*ref[:4], {k: v for k, v in ref[4].items() if not k.startswith(("final", "_final"))})
        assert jax.tree.structure(ours) == jax.tree.structure(ref)
        for x, y in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
            assert isinstance(x, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape
            _assert_same(x, y)
        ended.append(int(np.sum(ours[2] | ours[3])))
    if n > 6:  # some steps end a few episodes (few worlds resampled), one ends most of them (all resampled)
        assert 0 < min(e for e in ended if e) <= n // 16 < max(ended)
    # The packed env's state, and its sim's view of it, are the unpacked env's.
    ours_state, ref_state = numpy_env.unwrapped.state, jax_env.unwrapped.state
    for x, y in zip(jax.tree.leaves(ours_state), jax.tree.leaves(ref_state), strict=True):
        _assert_same(np.asarray(_raw(x)), np.asarray(_raw(y)))
    _assert_same(np.asarray(numpy_env.unwrapped.sim.data.states.pos), np.asarray(ref_state.sim.states.pos))


def _assert_same(x: np.ndarray, y: np.ndarray) -> None:
    """Flags and counters exactly; floats to float32 rounding: the two paths are separately compiled
    programs, and XLA may order a sum differently in each."""
    if np.issubdtype(x.dtype, np.floating):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    else:
        np.testing.assert_array_equal(x, y)


def _raw(x: jax.Array) -> jax.Array:
    return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x


def test_swarm_numpy_outputs_equal_the_unpacked_step():
    from crazyflow_envs.swarm import core

    # Short episodes, so the same-step autoreset of whole worlds happens on the packed state too.
    env = BatchedSwarmEnv(3, 4, max_episode_time=0.1)
    env.reset(seed=0)
    state = env.state
    unpacked = jax.jit(functools.partial(core.step, env.cfg))
    rng = np.random.default_rng(2)
    for _ in range(8):
        a = rng.uniform(-1, 1, (3, 4, 4)).astype(np.float32)
        state, ref = unpacked(state, env.sim.default_data, jnp.asarray(a))
        ours = env.step(a)
        assert jax.tree.structure(ours) == jax.tree.structure(jax.device_get(ref))
        for x, y in zip(jax.tree.leaves(ours), jax.tree.leaves(jax.device_get(ref)), strict=True):
            assert x.dtype == y.dtype and x.shape == y.shape
            _assert_same(x, y)
    assert np.asarray(state.steps).max() < 8  # worlds were reset on the way
    # The packed state, and the sim's view of it, are the unpacked step's.
    for x, y in zip(jax.tree.leaves(env.state), jax.tree.leaves(state), strict=True):
        _assert_same(np.asarray(_raw(x)), np.asarray(_raw(y)))
    _assert_same(np.asarray(env.sim.data.states.pos), np.asarray(state.sim.states.pos))
