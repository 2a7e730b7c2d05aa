"""Compose stages into the jitted step and reset functions.

Compiled functions are cached on the tuple of stage objects: a second `Sim` with the same
configuration reuses the first one's compiled step instead of tracing and compiling again.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from sim.fused import fused_advance
from sim.sharding import per_shard
from sim.stages import StageFn
from sim.state import SimData

StepFn = Callable[[SimData, int], SimData]
ResetStageFn = Callable[[SimData, jax.Array], SimData]


#: How `compile_step` runs the loop: "xla" (XLA's kernels, any backend), "pallas" (one fused
#: Triton kernel per call, NVIDIA GPUs, built-in stages only: `sim/fused.py`), "interpret" (that
#: kernel through Pallas' interpreter, any backend: for tests).
STEP_KERNELS = ("xla", "pallas", "interpret")


@functools.cache
def make_advance(stages: tuple[StageFn, ...], finalize: Callable[[SimData], SimData], kernel: str = "xla") -> StepFn:
    """The pure `(data, n_steps) -> data` that `compile_step` jits: `stages` n_steps times, then `finalize`.

    `kernel` is one of `STEP_KERNELS`; a pipeline with a user stage always runs on XLA.
    """
    if kernel not in STEP_KERNELS:
        raise ValueError(f"kernel must be one of {STEP_KERNELS}, got {kernel!r}")

    def run_stages(data: SimData) -> SimData:
        for stage in stages:
            data = stage(data)
        return data

    # The derivative is refreshed after the loop only, so the loop carries no buffers that nothing
    # inside it reads.
    def xla_advance(data: SimData, n_steps: int) -> SimData:
        once = run_stages(data)
        if n_steps > 1:
            once = _scan_variant(run_stages, data, once, n_steps)
        return finalize(once)

    inner = xla_advance
    if kernel != "xla":
        inner = fused_advance(stages, finalize, xla_advance, interpret=kernel == "interpret") or xla_advance

    def advance(data: SimData, n_steps: int) -> SimData:
        out = inner(data, n_steps)
        return out.replace(core=out.core.replace(mjx_synced=jnp.array(False)))

    return advance


@functools.cache
def compile_step(
    stages: tuple[StageFn, ...],
    finalize: Callable[[SimData], SimData],
    kernel: str = "xla",
    per_shard_devices: tuple[jax.Device, ...] | None = None,
) -> StepFn:
    """A jitted `(data, n_steps) -> data` running `stages` n_steps times, then `finalize` once.

    `kernel` is one of `STEP_KERNELS`; a pipeline with a user stage always runs on XLA. With
    `per_shard_devices`, each of them steps its own shard of the worlds (`sim.sharding.per_shard`).
    """
    advance = make_advance(stages, finalize, kernel)
    if per_shard_devices is not None:
        advance = per_shard(advance, per_shard_devices)

    # Leaf positions each (structure, n_steps) changes, recorded while tracing `step_changed`.
    changed: dict[tuple, tuple[bool, ...]] = {}

    # n_steps is static: loops like an env's substeps call it with one value over and over, and a
    # static length lets XLA specialise the loop.
    @functools.partial(jax.jit, static_argnames="n_steps")
    def step_changed(data: SimData, n_steps: int = 1) -> list[jax.Array]:
        once = advance(data, n_steps)
        leaves, treedef = jax.tree.flatten(data)
        new_leaves, new_def = jax.tree.flatten(once)
        if new_def != treedef:
            raise ValueError(f"step stages must keep the structure of SimData: got {new_def}, expected {treedef}")
        mask = tuple(a is not b for a, b in zip(new_leaves, leaves, strict=True))
        changed[(treedef, n_steps)] = mask
        return [leaf for leaf, m in zip(new_leaves, mask, strict=True) if m]

    # Every output of a compiled function costs a fresh buffer and a few microseconds of dispatch,
    # which dominates a one-world step(1); leaves no stage touches (parameters, most commands) are
    # therefore handed back as the very same arrays instead of being copied through XLA.
    def step(data: SimData, n_steps: int = 1) -> SimData:
        out = step_changed(data, n_steps=n_steps)
        leaves, treedef = jax.tree.flatten(data)
        it = iter(out)
        mask = changed[(treedef, n_steps)]
        return jax.tree.unflatten(treedef, [next(it) if m else leaf for leaf, m in zip(leaves, mask, strict=True)])

    step._cache_size = step_changed._cache_size  # type: ignore[attr-defined]
    step.lower = step_changed.lower  # type: ignore[attr-defined]
    step.advance = advance  # type: ignore[attr-defined]
    return step


def _scan_variant(run_stages: Callable[[SimData], SimData], data: SimData, once: SimData, n_steps: int) -> SimData:
    """Run `run_stages` n_steps times from `data`, carrying only the leaves a step changes.

    `once` is one traced step from `data`: leaves it hands back as the very same tracer (parameters,
    commands no stage writes) are loop invariants. The loop closes over them instead of carrying
    them, so XLA neither copies them every iteration nor returns them as fresh buffers, and a
    single step (`n_steps == 1`) needs no loop at all. `once` itself is dead code here.
    """
    leaves, treedef = jax.tree.flatten(data)
    once_leaves, once_def = jax.tree.flatten(once)
    if once_def != treedef:  # a stage changed the structure: carry everything
        return jax.lax.scan(lambda d, _: (run_stages(d), None), data, length=n_steps)[0]
    variant = [a is not b for a, b in zip(once_leaves, leaves, strict=True)]

    def merge(carry: list[jax.Array]) -> SimData:
        it = iter(carry)
        return jax.tree.unflatten(treedef, [next(it) if v else leaf for leaf, v in zip(leaves, variant, strict=True)])

    def body(carry: list[jax.Array], _: None) -> tuple[list[jax.Array], None]:
        new = jax.tree.leaves(run_stages(merge(carry)))
        return [leaf for leaf, v in zip(new, variant, strict=True) if v], None

    carry, _ = jax.lax.scan(body, [leaf for leaf, v in zip(leaves, variant, strict=True) if v], length=n_steps)
    return merge(carry)


def _world_mask(mask: jax.Array, leaf: jax.Array) -> jax.Array:
    return mask.reshape(mask.shape + (1,) * (leaf.ndim - 1))


def restore_defaults(data: SimData, default_data: SimData, mask: jax.Array) -> SimData:
    """Return masked worlds to `default_data` (state, controls, parameters, step counter)."""

    def pick(new: jax.Array, old: jax.Array) -> jax.Array:
        return jnp.where(_world_mask(mask, new), new, old)

    new = (default_data.states, default_data.states_deriv, default_data.controls, default_data.params)
    restored = jax.tree.map(pick, new, (data.states, data.states_deriv, data.controls, data.params))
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
