"""The fused GPU step: `step(n)` of the built-in stages as one Pallas (Triton) kernel.

XLA runs one sim step as about 31 GPU kernels that hand the state to each other through memory:
2,037 bytes per drone-step, so at 1,048,576 worlds the step runs at the card's bandwidth
(BENCHMARKS.md, "floor"). Here every kernel instance loads one block of drones' state, controller
memories and parameters once, runs all `n_steps` sim steps on them in registers, and writes back
only what changed, plus the derivative the step refreshes at the end: memory traffic per call
instead of per sim step.

Layout. The kernel reads and writes the public arrays as they are, viewed as (W * D, k) rows
(a free reshape): component c of a block's drones is the lane `ref[:, c]`, and `sim.soa`'s stages
run on tuples of lanes. No layout copy runs before or after the kernel, except padding to a
multiple of `BLOCK` drones (repeating the last) when W * D is not one. Per-world step counters
`(W, 1)` are broadcast to every drone of their world and read back from its first drone.

Gradients. Pallas kernels have no derivative rules, so the fused step is a `jax.custom_jvp` whose
derivative is the XLA step's (the same arithmetic, `tests/sim/test_fused.py`): `jax.grad` through
a GPU rollout works and differentiates the XLA loop.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from sim import soa
from sim.stages import StageFn
from sim.state import SimData

#: Drones per kernel instance; with 4 warps of 32 threads, one drone per thread.
BLOCK = 128
NUM_WARPS = 4

AdvanceFn = Callable[[SimData, int], SimData]


def fused_twins(stages: tuple[StageFn, ...], finalize: StageFn) -> tuple[tuple[StageFn, ...], StageFn] | None:
    """Per-component twins of `stages` and `finalize`, or None when any of them is not built in."""
    fast, final = soa.soa_stages(stages), soa.soa_stages((finalize,))
    if fast is None or final is None:
        return None
    return fast, final[0]


def _lane_tree(data: SimData) -> tuple:
    """State, controller memories, parameters and step counters: what the kernel holds per drone."""
    return data.states, data.controls, data.params, data.core.steps


def _with_lanes(data: SimData, tree: tuple) -> SimData:
    states, controls, params, steps = tree
    return data.replace(states=states, controls=controls, params=params, core=data.core.replace(steps=steps))


def _used_inputs(fn: Callable[[list[jax.Array]], list[jax.Array]], avals: list[jax.ShapeDtypeStruct]) -> list[bool]:
    """Which of `fn`'s inputs its traced computation reads (the rest need no memory traffic)."""
    closed = jax.make_jaxpr(fn)(avals)
    read = {id(v) for eqn in closed.jaxpr.eqns for v in eqn.invars} | {id(v) for v in closed.jaxpr.outvars}
    return [id(v) in read for v in closed.jaxpr.invars]


def _compiler_params() -> object | None:
    """Triton launch settings (the class moved between JAX versions; defaults are used without it)."""
    from jax.experimental.pallas import triton as plgpu

    cls = getattr(plgpu, "CompilerParams", None) or getattr(plgpu, "TritonCompilerParams", None)
    return None if cls is None else cls(num_warps=NUM_WARPS, num_stages=1)


def _unpack(get: Callable[[int], jax.Array], rest: tuple[int, ...]) -> object:
    """Lanes of one leaf in `sim.soa`'s layout: a lane, a tuple of lanes, or a tuple of tuples.

    `get(c)` is the lane of flat component c; `rest` the leaf's shape after (W, D).
    """
    if not rest:
        return get(0)
    if len(rest) == 1:
        return tuple(get(i) for i in range(rest[0]))
    rows, cols = rest
    return tuple(tuple(get(i * cols + j) for j in range(cols)) for i in range(rows))


def _components(rest: tuple[int, ...]) -> int:
    return math.prod(rest)


def make_fused_advance(
    fast: tuple[StageFn, ...], final: StageFn, fallback: AdvanceFn, interpret: bool = False
) -> AdvanceFn:
    """`(data, n_steps) -> data`: `fast` n_steps times, then `final`, in one Pallas kernel.

    Args:
        fast: per-component stages (`fused_twins`), run in order every sim step.
        final: per-component stage run once after the loop (the derivative refresh).
        fallback: the XLA step, for data the kernel does not hold (boolean leaves).
        interpret: run the kernel with Pallas' interpreter (any backend, slow): for tests on a CPU.
    """

    def run(data: SimData) -> SimData:
        for stage in fast:
            data = stage(data)
        return data

    def advance(data: SimData, n_steps: int) -> SimData:
        leaves, treedef = jax.tree.flatten(_lane_tree(data))
        w, d = data.core.n_worlds, data.core.n_drones
        if any(leaf.dtype == jnp.bool_ or leaf.shape[:2] not in ((w, d), (w, 1)) for leaf in leaves):
            return fallback(data, n_steps)
        n = w * d
        n_pad = -(-n // BLOCK) * BLOCK
        rests = [leaf.shape[2:] for leaf in leaves]
        sizes = [_components(rest) for rest in rests]
        starts = [int(x) for x in np.cumsum([0, *sizes[:-1]])]  # first lane of each leaf
        # One flat list of lanes (every component of every leaf) and the tree `sim.soa` expects.
        lane_avals = [
            jax.ShapeDtypeStruct((BLOCK,), leaf.dtype) for leaf in leaves for _ in range(_components(leaf.shape[2:]))
        ]

        def split_tree(lanes: list[jax.Array]) -> tuple:
            parts = [_unpack(lambda c, o=o: lanes[o + c], rest) for o, rest in zip(starts, rests, strict=True)]
            return treedef.unflatten(parts)

        def flat(tree: tuple) -> list[jax.Array]:
            return jax.tree.leaves(tree)

        # Which lanes a sim step writes (the loop carries those), from one abstract trace:
        # parameters and untouched commands stay loop invariants.
        written: list[bool] = []

        def probe(lanes: list[jax.Array]) -> None:
            new = run(_with_lanes(data, split_tree(lanes)))
            written.extend(a is not b for a, b in zip(flat(_lane_tree(new)), lanes, strict=True))

        jax.eval_shape(probe, lane_avals)
        # A leaf is stored back whole when the loop writes any of its components.
        stored = [any(written[o : o + k]) for o, k in zip(starts, sizes, strict=True)]

        def body(lanes: list[jax.Array]) -> list[jax.Array]:
            def merge(carry: list[jax.Array]) -> SimData:
                it = iter(carry)
                full = [next(it) if wr else lane for lane, wr in zip(lanes, written, strict=True)]
                return _with_lanes(data, split_tree(full))

            def one_step(_: int, carry: list[jax.Array]) -> list[jax.Array]:
                new = flat(_lane_tree(run(merge(carry))))
                return [lane for lane, wr in zip(new, written, strict=True) if wr]

            carry = [lane for lane, wr in zip(lanes, written, strict=True) if wr]
            carry = one_step(0, carry) if n_steps == 1 else jax.lax.fori_loop(0, n_steps, one_step, carry)
            state = merge(carry)
            out = flat(_lane_tree(state))
            kept = [out[o + c] for o, k, st in zip(starts, sizes, stored, strict=True) if st for c in range(k)]
            return kept + flat(final(state).states_deriv)

        lanes_used = _used_inputs(body, lane_avals)
        passed = [any(lanes_used[o : o + k]) for o, k in zip(starts, sizes, strict=True)]  # leaves the kernel reads

        def kernel(*refs: object) -> None:
            in_refs = iter(refs[: sum(passed)])
            out_refs = refs[sum(passed) :]
            lanes = []
            for leaf, k, p in zip(leaves, sizes, passed, strict=True):
                ref = next(in_refs) if p else None
                lanes += [ref[:, c] if p else jnp.zeros((BLOCK,), leaf.dtype) for c in range(k)]
            values = iter(body(lanes))
            for ref, k in zip(out_refs, out_sizes, strict=True):
                for c in range(k):
                    ref[:, c] = next(values)

        def to_rows(leaf: jax.Array, k: int) -> jax.Array:
            rows = jnp.broadcast_to(leaf, (w, d, *leaf.shape[2:])).reshape(n, k)
            return rows if n_pad == n else jnp.pad(rows, ((0, n_pad - n), (0, 0)), mode="edge")

        deriv_fields = jax.eval_shape(lambda ls: final(_with_lanes(data, split_tree(ls))).states_deriv, lane_avals)
        out_leaves = [(leaf, k) for leaf, k, st in zip(leaves, sizes, stored, strict=True) if st]
        deriv_parts = jax.tree.leaves(deriv_fields, is_leaf=lambda x: isinstance(x, tuple))
        out_sizes = [k for _, k in out_leaves] + [len(part) for part in deriv_parts]
        out_dtypes = [leaf.dtype for leaf, _ in out_leaves] + [part[0].dtype for part in deriv_parts]

        outs = pl.pallas_call(
            kernel,
            out_shape=[jax.ShapeDtypeStruct((n_pad, k), dt) for k, dt in zip(out_sizes, out_dtypes, strict=True)],
            grid=(n_pad // BLOCK,),
            in_specs=[pl.BlockSpec((BLOCK, k), lambda i: (i, 0)) for k, p in zip(sizes, passed, strict=True) if p],
            out_specs=[pl.BlockSpec((BLOCK, k), lambda i: (i, 0)) for k in out_sizes],
            interpret=interpret,
            compiler_params=None if interpret else _compiler_params(),
            name="fused_sim_step",
        )(*[to_rows(leaf, k) for leaf, k, p in zip(leaves, sizes, passed, strict=True) if p])

        def back(rows: jax.Array, like: jax.Array) -> jax.Array:
            full = rows[:n].reshape(w, d, *like.shape[2:])
            return full[:, : like.shape[1]]

        outs = iter(outs)
        new_leaves = [back(next(outs), leaf) if st else leaf for leaf, st in zip(leaves, stored, strict=True)]
        new = _with_lanes(data, treedef.unflatten(new_leaves))
        old_deriv, deriv_def = jax.tree.flatten(data.states_deriv)
        deriv = deriv_def.unflatten([back(rows, like) for rows, like in zip(outs, old_deriv, strict=True)])
        return new.replace(states_deriv=deriv)

    return advance


def changed_leaves(advance: AdvanceFn, data: SimData, n_steps: int) -> tuple[bool, ...]:
    """Per leaf of `data`: does `advance` hand back a new array (traced abstractly; nothing runs)."""
    mask: list[bool] = []

    def probe(d: SimData) -> None:
        new = jax.tree.leaves(advance(d, n_steps))
        mask.extend(a is not b for a, b in zip(new, jax.tree.leaves(d), strict=True))

    jax.eval_shape(probe, data)
    return tuple(mask)


def with_xla_derivative(fused: AdvanceFn, xla: AdvanceFn) -> AdvanceFn:
    """`fused`'s values with `xla`'s derivatives (`jax.jvp`, `jax.grad`, `jax.vjp` all work).

    Only the leaves the fused step writes pass through the `custom_jvp`: the others keep their
    identity, so parameters are not copied into fresh buffers on every call.
    """

    def advance(data: SimData, n_steps: int) -> SimData:
        mask = changed_leaves(fused, data, n_steps)
        leaves, treedef = jax.tree.flatten(data)

        def pick(d: SimData) -> list[jax.Array]:
            return [leaf for leaf, m in zip(jax.tree.leaves(d), mask, strict=True) if m]

        @jax.custom_jvp
        def written(d: SimData) -> list[jax.Array]:
            return pick(fused(d, n_steps))

        @written.defjvp
        def written_jvp(primals: tuple, tangents: tuple) -> tuple:
            return jax.jvp(lambda d: pick(xla(d, n_steps)), primals, tangents)

        it = iter(written(data))
        return treedef.unflatten([next(it) if m else leaf for leaf, m in zip(leaves, mask, strict=True)])

    return advance


@functools.cache
def fused_advance(
    stages: tuple[StageFn, ...], finalize: StageFn, xla: AdvanceFn, interpret: bool = False
) -> AdvanceFn | None:
    """The fused step of a pipeline with the XLA step's derivatives, or None if it has a user stage."""
    twins = fused_twins(stages, finalize)
    if twins is None:
        return None
    return with_xla_derivative(make_fused_advance(*twins, fallback=xla, interpret=interpret), xla)
