"""Hand a step's outputs to NumPy in one device-to-host copy per dtype instead of one per array.

An env step returns about 18 arrays (observation dict, reward, flags, info and reward terms).
Fetching each one costs a fixed ~40 us on the CPU backend, which at 1024 envs and one sim substep
was more than half of the step (0.6 of 1.0 ms of jitted work). Inside the jitted step the outputs
are packed into one (N, k) buffer per dtype (`sim.packing`); on the host `unpack` cuts the NumPy
buffers back into the original tree (as views, no further copies).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax

from sim.packing import Layout, layout_of, pack, unpack

__all__ = ["Layout", "layout_of", "pack", "packed_step", "unpack"]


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
