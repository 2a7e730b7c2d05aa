"""`jax.random` draws along one flat axis: the same numbers, compiled faster.

XLA:CPU takes seconds to compile the threefry bit generator for an array whose last axis is short
and not a multiple of the vector width: on the 2-core CPU a (256, 9) uniform took 9.5 s to compile
and the same 2304 numbers drawn as (2304,) 1.5 s; (256, 4) 3.8 s (BENCHMARKS.md, "Seventh
session"). JAX numbers the bits of a draw by the flat index of each element (with and without
`jax_threefry_partitionable`), so the flat draw, reshaped, is the shaped draw bit for bit
(`tests/envs/test_draws.py`). Inside a larger jitted program XLA may fuse the arithmetic around the
draw differently, so a trained run's numbers can change in the last bits (seed 0 of the ppo_jax
ReachPos recipe: the same 458,752 steps to 95 %, 0.996 held-out success instead of 1.000).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike, DTypeLike


def uniform(
    key: jax.Array, shape: Sequence[int], dtype: DTypeLike = jnp.float32, minval: ArrayLike = 0.0,
    maxval: ArrayLike = 1.0,
) -> jax.Array:  # fmt: skip
    """`jax.random.uniform(key, shape, dtype, minval, maxval)`, bit for bit."""
    shape = tuple(shape)
    n = math.prod(shape)
    low, high = (jnp.broadcast_to(jnp.asarray(v, dtype), shape).reshape(n) for v in (minval, maxval))
    return jax.random.uniform(key, (n,), dtype, low, high).reshape(shape)


def normal(key: jax.Array, shape: Sequence[int], dtype: DTypeLike = jnp.float32) -> jax.Array:
    """`jax.random.normal(key, shape, dtype)`, bit for bit."""
    shape = tuple(shape)
    return jax.random.normal(key, (math.prod(shape),), dtype).reshape(shape)
