"""Hand a step's outputs to NumPy in one device-to-host copy per dtype instead of one per array.

An env step returns about 18 arrays (observation dict, reward, flags, info and reward terms).
Fetching each one costs a fixed ~40 us on the CPU backend, which at 1024 envs and one sim substep
was more than half of the step (0.6 of 1.0 ms of jitted work). Inside the jitted step, `pack`
concatenates every (N, ...) leaf of one dtype into a single (N, k) buffer; on the host `unpack`
cuts the NumPy buffers back into the original tree (as views, no further copies).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each leaf of a tree lives in the packed buffers.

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


def unpack(layout: Layout, buffers: tuple[np.ndarray, ...]) -> Any:  # noqa: ANN401
    """The tree back from host copies of `pack`'s buffers; leaves are views into them."""
    leaves = [buffers[g][:, a:b].reshape((-1, *shape)) for g, a, b, shape in layout.slots]
    return jax.tree.unflatten(layout.treedef, leaves)


def packed_step(step: Callable[[Any, Any, jax.Array], tuple[Any, Any]]) -> Callable:
    """Jit `step(state, default_sim, action) -> (state, outputs)` with its outputs packed.

    The result `(state, default_sim, action) -> (state, buffers, layout)` returns the buffers still
    on the device; `unpack(layout, jax.device_get(buffers))` gives the outputs as NumPy. Every
    output leaf must have the action's leading (world) dimension.
    """
    layouts: dict[tuple, Layout] = {}  # filled while tracing, one entry per action shape

    @jax.jit
    def run(state: Any, default_sim: Any, action: jax.Array) -> tuple[Any, tuple[jax.Array, ...]]:  # noqa: ANN401
        state, out = step(state, default_sim, action)
        layout = layouts[action.shape] = layout_of(out, action.shape[0])
        return state, pack(layout, out)

    def call(state: Any, default_sim: Any, action: jax.Array) -> tuple[Any, tuple[jax.Array, ...], Layout]:  # noqa: ANN401
        state, buffers = run(state, default_sim, action)
        return state, buffers, layouts[action.shape]

    return call
