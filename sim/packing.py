"""Many arrays as one buffer per dtype: fewer buffers per call where each buffer costs a fixed price.

A compiled JAX call pays about 2 us per array it returns and a device-to-host copy about 40 us per
array on the CPU backend, whatever the array's size. `pack` concatenates every (n, ...) leaf of one
dtype into a single (n, k) buffer inside a jitted function; `unpack` cuts such buffers back into
the original tree: inside `jax.jit` (slices XLA fuses into their consumers) or on the host (NumPy
views, no copies). The env step's outputs (`crazyflow_envs/driver.py`) and the small-batch
`Sim.step` (`sim/packed_step.py`) both travel this way.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each leaf of a tree lives in the packed buffers (hashable: usable as a static argument).

    Attributes:
        treedef: structure of the tree.
        dtypes: dtype of each packed buffer, in buffer order.
        slots: per leaf, (buffer index, first column, last column + 1, trailing shape).
    """

    treedef: Any
    dtypes: tuple[np.dtype, ...]
    slots: tuple[tuple[int, int, int, tuple[int, ...]], ...]


def layout_of(tree: Any, n: int) -> Layout:  # noqa: ANN401
    """Layout of `tree`, whose leaves all have the leading dimension `n` (arrays or shape structs)."""
    leaves, treedef = jax.tree.flatten(tree)
    dtypes: list[np.dtype] = []
    width: list[int] = []
    slots = []
    for leaf in leaves:
        if leaf.ndim == 0 or leaf.shape[0] != n:
            raise ValueError(f"pack: every leaf needs the leading dimension {n}, got shape {leaf.shape}")
        dt = np.dtype(leaf.dtype)
        if dt not in dtypes:
            dtypes.append(dt)
            width.append(0)
        g = dtypes.index(dt)
        k = int(np.prod(leaf.shape[1:], dtype=int))
        slots.append((g, width[g], width[g] + k, tuple(leaf.shape[1:])))
        width[g] += k
    return Layout(treedef, tuple(dtypes), tuple(slots))


def pack(layout: Layout, tree: Any) -> tuple[jax.Array, ...]:  # noqa: ANN401
    """One (n, k) buffer per dtype of `layout` (call inside `jax.jit`)."""
    parts: list[list[jax.Array]] = [[] for _ in layout.dtypes]
    for leaf, (g, _, _, _) in zip(jax.tree.leaves(tree), layout.slots, strict=True):
        parts[g].append(leaf.reshape(leaf.shape[0], -1))
    return tuple(jnp.concatenate(p, axis=1) for p in parts)


def unpack(layout: Layout, buffers: tuple[Any, ...]) -> Any:  # noqa: ANN401
    """The tree back from `pack`'s buffers: traced arrays inside `jax.jit`, or NumPy views of host copies."""
    leaves = [buffers[g][:, a:b].reshape((-1, *shape)) for g, a, b, shape in layout.slots]
    return jax.tree.unflatten(layout.treedef, leaves)
