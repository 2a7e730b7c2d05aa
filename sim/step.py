"""Compose stages into the jitted step and reset functions.

Compiled functions are cached on the tuple of stage objects: a second `Sim` with the same
configuration reuses the first one's compiled step instead of tracing and compiling again.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from sim.config import Dynamics
from sim.dynamics import DYNAMICS
from sim.stages import StageFn, dynamics_input
from sim.state import SimData

StepFn = Callable[[SimData, int], SimData]
ResetStageFn = Callable[[SimData, jax.Array], SimData]
ResetFn = Callable[[SimData, SimData, jax.Array | None], SimData]


@functools.cache
def make_refresh_deriv(dynamics: Dynamics) -> Callable[[SimData], SimData]:
    """Stage run once after the scan: the state derivative at the new state and held commands."""
    dyn = DYNAMICS[dynamics]

    def refresh_deriv(data: SimData) -> SimData:
        return data.replace(states_deriv=dyn(data.states, dynamics_input(data, dynamics), data.params))

    return refresh_deriv


@functools.cache
def compile_step(stages: tuple[StageFn, ...], finalize: Callable[[SimData], SimData]) -> StepFn:
    """A jitted `(data, n_steps) -> data` running `stages` n_steps times, then `finalize` once."""

    def single_step(data: SimData, _: None) -> tuple[SimData, None]:
        for stage in stages:
            data = stage(data)
        return data, None

    # n_steps is static: loops like an env's substeps call it with one value over and over, and a
    # static length lets XLA specialise the loop. The derivative is refreshed after the loop only,
    # so the loop carries no buffers that nothing inside it reads.
    @functools.partial(jax.jit, static_argnames="n_steps")
    def step(data: SimData, n_steps: int = 1) -> SimData:
        data, _ = jax.lax.scan(single_step, data, length=n_steps)
        data = finalize(data)
        return data.replace(core=data.core.replace(mjx_synced=jnp.array(False)))

    return step


def _world_mask(mask: jax.Array, leaf: jax.Array) -> jax.Array:
    return mask.reshape(mask.shape + (1,) * (leaf.ndim - 1))


def restore_defaults(data: SimData, default_data: SimData, mask: jax.Array) -> SimData:
    """Return masked worlds to `default_data` (state, controls, parameters, step counter)."""

    def pick(new: jax.Array, old: jax.Array) -> jax.Array:
        return jnp.where(_world_mask(mask, new), new, old)

    restored = jax.tree.map(pick, (default_data.states, default_data.states_deriv, default_data.controls,
                                   default_data.params), (data.states, data.states_deriv, data.controls, data.params))  # fmt: skip
    states, states_deriv, controls, params = restored
    core = data.core.replace(steps=jnp.where(mask[:, None], 0, data.core.steps), mjx_synced=jnp.array(False))
    return data.replace(states=states, states_deriv=states_deriv, controls=controls, params=params, core=core)


@functools.cache
def compile_reset(stages: tuple[ResetStageFn, ...]) -> Callable[[SimData, SimData, jax.Array], SimData]:
    """A jitted `(data, default_data, mask) -> data`: restore masked worlds, then run `stages`."""

    @jax.jit
    def reset(data: SimData, default_data: SimData, mask: jax.Array) -> SimData:
        data = restore_defaults(data, default_data, mask)
        for stage in stages:
            data = stage(data, mask)
        return data

    return reset
