"""Any non-negative int seed (as Gymnasium documents) reduced to the sim's JAX key; env state to and from the host."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

_WORD = 0xFFFFFFFF


def check_seed(seed: Any) -> int | None:  # noqa: ANN401
    """`seed` as a Python int (or None); ValueError for anything but a non-negative integer."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    return int(seed)


def seed_sim(sim: Any, seed: int) -> None:  # noqa: ANN401
    """Restart `sim`'s random stream from any non-negative int.

    `jax.random.key` keeps only the low 32 bits of a seed without x64, so the sim is seeded with
    those (seeds below 2**32 keep their key) and every further 32-bit piece is folded into the
    key: different seeds give different streams however large they are.
    """
    assert seed >= 0, seed  # callers pass seeds through `check_seed`
    sim.seed(seed & _WORD)
    rest = seed >> 32
    if not rest:
        return
    key = sim.data.core.rng_key
    while rest:
        key = jax.random.fold_in(key, np.uint32(rest & _WORD))
        rest >>= 32
    key = sim._place(key)
    sim.data = sim.data.replace(core=sim.data.core.replace(rng_key=key))
    sim.default_data = sim.default_data.replace(core=sim.default_data.core.replace(rng_key=key))


def to_host(tree: Any) -> Any:  # noqa: ANN401
    """NumPy copy of a pytree; typed PRNG keys travel as their raw key data."""

    def get(x: Any) -> Any:  # noqa: ANN401
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return _KeyData(np.asarray(jax.random.key_data(x)), str(jax.random.key_impl(x)))
        return np.asarray(x)

    return jax.tree.map(get, tree)


def from_host(tree: Any) -> Any:  # noqa: ANN401
    """Inverse of `to_host` (JAX arrays on the default device)."""

    def put(x: Any) -> Any:  # noqa: ANN401
        if isinstance(x, _KeyData):
            return jax.random.wrap_key_data(x.data, impl=x.impl)
        return jnp.asarray(x)

    return jax.tree.map(put, tree, is_leaf=lambda x: isinstance(x, _KeyData))


@dataclasses.dataclass(frozen=True)
class _KeyData:
    data: np.ndarray
    impl: str
