"""`crazyflow_envs.draws` gives `jax.random`'s numbers: same seeds keep their episodes and rollouts."""

import jax
import jax.numpy as jnp
import pytest

from crazyflow_envs import draws


@pytest.mark.parametrize("shape", [(2, 1, 9), (5,)])
def test_same_numbers_as_jax_random(shape: tuple[int, ...]) -> None:
    key = jax.random.key(3)
    assert jnp.array_equal(draws.uniform(key, shape), jax.random.uniform(key, shape))
    assert jnp.array_equal(draws.normal(key, shape), jax.random.normal(key, shape))


def test_bounds_broadcast_like_jax_random_inside_jit() -> None:
    low, high = jnp.array([-1.0, 0.0, 0.5]), jnp.array([1.0, 2.0, 3.0])
    args = ((9, 3), jnp.float32, low, high)
    ours, theirs = jax.jit(lambda k: (draws.uniform(k, *args), jax.random.uniform(k, *args)))(jax.random.key(0))
    assert jnp.array_equal(ours, theirs)
    assert bool(jnp.all((ours >= low) & (ours < high)))
