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

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from sim import soa
from sim.stages import StageFn
from sim.state import SimData
from sim.structs import changed_leaves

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


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where each leaf of `_lane_tree(data)` lives: as (W * D, k) rows outside, as k lanes inside.

    Leaf i is `(W, D, *rests[i])` (or `(W, 1)`: step counters); its k = sizes[i] components are
    lanes starts[i] ... starts[i] + k - 1 of the kernel's flat lane list.
    """

    treedef: jax.tree_util.PyTreeDef
    rests: tuple[tuple[int, ...], ...]
    dtypes: tuple[jnp.dtype, ...]
    n_worlds: int
    n_drones: int

    @property
    def sizes(self) -> list[int]:
        return [math.prod(rest) for rest in self.rests]

    @property
    def starts(self) -> list[int]:
        return [int(x) for x in np.cumsum([0, *self.sizes[:-1]])]

    @property
    def n(self) -> int:
        return self.n_worlds * self.n_drones

    @property
    def n_pad(self) -> int:
        return -(-self.n // BLOCK) * BLOCK

    def lane_avals(self) -> list[jax.ShapeDtypeStruct]:
        return [
            jax.ShapeDtypeStruct((BLOCK,), dt) for dt, k in zip(self.dtypes, self.sizes, strict=True) for _ in range(k)
        ]

    def tree(self, lanes: list[jax.Array]) -> tuple:
        """The lane tree `sim.soa`'s stages expect, from the flat lane list."""
        parts = [_unpack(lambda c, o=o: lanes[o + c], rest) for o, rest in zip(self.starts, self.rests, strict=True)]
        return self.treedef.unflatten(parts)

    def per_leaf(self, per_lane: list[bool]) -> list[bool]:
        """Per leaf: is any of its lanes flagged."""
        return [any(per_lane[o : o + k]) for o, k in zip(self.starts, self.sizes, strict=True)]

    def to_rows(self, leaf: jax.Array) -> jax.Array:
        """`leaf` as (n_pad, k) rows, per-world leaves broadcast to every drone."""
        w, d = self.n_worlds, self.n_drones
        rows = jnp.broadcast_to(leaf, (w, d, *leaf.shape[2:])).reshape(self.n, -1)
        return rows if self.n_pad == self.n else jnp.pad(rows, ((0, self.n_pad - self.n), (0, 0)), mode="edge")

    def from_rows(self, rows: jax.Array, like: jax.Array) -> jax.Array:
        """(n_pad, k) rows back to `like`'s shape; a per-world leaf from each world's first drone."""
        full = rows[: self.n].reshape(self.n_worlds, self.n_drones, *like.shape[2:])
        return full[:, : like.shape[1]]


def _written_lanes(run: StageFn, data: SimData, layout: _Layout) -> list[bool]:
    """Which lanes one sim step writes, from an abstract trace (the loop carries only those)."""
    written: list[bool] = []

    def probe(lanes: list[jax.Array]) -> None:
        new = run(_with_lanes(data, layout.tree(lanes)))
        written.extend(a is not b for a, b in zip(jax.tree.leaves(_lane_tree(new)), lanes, strict=True))

    jax.eval_shape(probe, layout.lane_avals())
    return written


def _kernel_body(
    run: StageFn, final: StageFn, data: SimData, layout: _Layout, n_steps: int
) -> tuple[Callable[[list[jax.Array]], list[jax.Array]], list[bool]]:
    """`(lanes) -> stored lanes + derivative lanes` of one block, and which leaves are stored.

    The loop carries the lanes a step writes; the others (parameters, untouched commands) are
    loop invariants. A leaf is stored back whole when the loop writes any of its components.
    """
    written = _written_lanes(run, data, layout)
    stored = layout.per_leaf(written)

    def body(lanes: list[jax.Array]) -> list[jax.Array]:
        def merge(carry: list[jax.Array]) -> SimData:
            it = iter(carry)
            full = [next(it) if wr else lane for lane, wr in zip(lanes, written, strict=True)]
            return _with_lanes(data, layout.tree(full))

        def one_step(_: int, carry: list[jax.Array]) -> list[jax.Array]:
            new = jax.tree.leaves(_lane_tree(run(merge(carry))))
            return [lane for lane, wr in zip(new, written, strict=True) if wr]

        carry = [lane for lane, wr in zip(lanes, written, strict=True) if wr]
        carry = one_step(0, carry) if n_steps == 1 else jax.lax.fori_loop(0, n_steps, one_step, carry)
        state = merge(carry)
        out = jax.tree.leaves(_lane_tree(state))
        kept = [
            out[o + c] for o, k, st in zip(layout.starts, layout.sizes, stored, strict=True) if st for c in range(k)
        ]
        return kept + jax.tree.leaves(final(state).states_deriv)

    return body, stored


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
        from jax.experimental import pallas as pl  # here, not at the top: 0.5 s of every import, used on GPUs only

        leaves, treedef = jax.tree.flatten(_lane_tree(data))
        w, d = data.core.n_worlds, data.core.n_drones
        if any(leaf.dtype == jnp.bool_ or leaf.shape[:2] not in ((w, d), (w, 1)) for leaf in leaves):
            return fallback(data, n_steps)
        layout = _Layout(treedef, tuple(leaf.shape[2:] for leaf in leaves), tuple(x.dtype for x in leaves), w, d)
        body, stored = _kernel_body(run, final, data, layout, n_steps)
        passed = layout.per_leaf(_used_inputs(body, layout.lane_avals()))  # leaves the kernel reads
        old_deriv, deriv_def = jax.tree.flatten(data.states_deriv)
        out_like = [leaf for leaf, st in zip(leaves, stored, strict=True) if st] + old_deriv
        out_sizes = [math.prod(x.shape[2:]) for x in out_like]

        def kernel(*refs: object) -> None:
            in_refs, out_refs = iter(refs[: sum(passed)]), refs[sum(passed) :]
            lanes = []
            for dtype, k, p in zip(layout.dtypes, layout.sizes, passed, strict=True):
                ref = next(in_refs) if p else None
                lanes += [ref[:, c] if p else jnp.zeros((BLOCK,), dtype) for c in range(k)]
            values = iter(body(lanes))
            for ref, k in zip(out_refs, out_sizes, strict=True):
                for c in range(k):
                    ref[:, c] = next(values)

        outs = pl.pallas_call(
            kernel,
            out_shape=[
                jax.ShapeDtypeStruct((layout.n_pad, k), x.dtype) for k, x in zip(out_sizes, out_like, strict=True)
            ],
            grid=(layout.n_pad // BLOCK,),
            in_specs=[
                pl.BlockSpec((BLOCK, k), lambda i: (i, 0)) for k, p in zip(layout.sizes, passed, strict=True) if p
            ],
            out_specs=[pl.BlockSpec((BLOCK, k), lambda i: (i, 0)) for k in out_sizes],
            interpret=interpret,
            compiler_params=None if interpret else _compiler_params(),
            name="fused_sim_step",
        )(*[layout.to_rows(leaf) for leaf, p in zip(leaves, passed, strict=True) if p])

        outs = iter(outs)
        new_leaves = [layout.from_rows(next(outs), x) if st else x for x, st in zip(leaves, stored, strict=True)]
        deriv = deriv_def.unflatten([layout.from_rows(rows, like) for rows, like in zip(outs, old_deriv, strict=True)])
        return _with_lanes(data, treedef.unflatten(new_leaves)).replace(states_deriv=deriv)

    return advance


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
