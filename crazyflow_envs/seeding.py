"""Seeds as Gymnasium documents them (any non-negative int, or None); env state to and from the host."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sim import config as sim_config


def check_seed(seed: Any) -> int | None:  # noqa: ANN401
    """`seed` as a Python int (or None); ValueError for anything but a non-negative integer.

    Any size: `Sim.seed` folds every 32-bit word of a large seed into the key (`sim.state.seed_key`).
    """
    if seed is None:
        return None
    try:
        return sim_config.check_seed(seed, "seed")
    except ValueError:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}") from None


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
