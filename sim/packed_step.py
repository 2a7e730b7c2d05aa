"""`Sim.step` for small batches: the leaves a step changes stay packed from one call to the next.

At a few drones a call of the compiled step costs what JAX charges per array, not its arithmetic:
about 2 us per array it returns and 0.25 us per argument on the 2-core CPU, and `Sim.step(1)` of
one world with attitude control returns 22 arrays (BENCHMARKS.md, "Latency"). Up to
`MAX_PACKED_DRONES` drones a `Sim` therefore keeps the leaves its step changes as one buffer per
dtype (`sim.packing`) between calls, hands the buffers from one step to the next, and cuts them
back into `SimData` only when `sim.data` is read. A command set through `Sim.*_control` rides
along as an argument of the next step instead of being moved to the device on its own.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import numpy as np

from sim.config import Control
from sim.packing import Layout, layout_of, pack, unpack
from sim.state import SimData, stage_command
from sim.step import StepFn
from sim.structs import changed_leaves

#: Drones (n_worlds * n_drones) up to which `Sim.step` runs packed. Above it the copy into the
#: buffers costs more than the arrays it saves (measured 2026-12-14, BENCHMARKS.md "Latency").
MAX_PACKED_DRONES = 256

Buffers = tuple[jax.Array, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class PackedSpec:
    """Which leaves of a `SimData` travel packed (a static argument of the packed step).

    Compared and hashed by identity: `packed_spec` hands out one object per distinct spec, so
    `Sim.step` can tell "same spec" with `is` and the jit cache lookup hashes no tuples.

    Attributes:
        treedef: structure of the `SimData`.
        packed: per leaf, whether it lives in the buffers (it changes and has the world axis).
        loose: per leaf, whether it changes but has no world axis (the scalar MJX flag): such
            leaves travel as arrays of their own.
        layout: where the packed leaves sit in the buffers.
    """

    treedef: Any
    packed: tuple[bool, ...]
    loose: tuple[bool, ...]
    layout: Layout

    def split(self, data: SimData) -> tuple[Buffers, list[jax.Array]]:
        """(buffers of the packed leaves, the loose leaves); call inside `jax.jit`."""
        leaves = jax.tree.leaves(data)
        picked = [leaf for leaf, p in zip(leaves, self.packed, strict=True) if p]
        return pack(self.layout, picked), [leaf for leaf, lo in zip(leaves, self.loose, strict=True) if lo]

    def join(self, base: SimData, packed: list[jax.Array], loose: list[jax.Array]) -> SimData:
        """`base` with its packed and loose leaves replaced by `packed` and `loose`."""
        it_packed, it_loose = iter(packed), iter(loose)
        leaves = [
            next(it_packed) if p else next(it_loose) if lo else leaf
            for leaf, p, lo in zip(jax.tree.leaves(base), self.packed, self.loose, strict=True)
        ]
        return jax.tree.unflatten(self.treedef, leaves)


_SPECS: dict[tuple, PackedSpec] = {}  # by (advance, control, structure, n_steps)
_DISTINCT: dict[tuple, PackedSpec] = {}  # by content: step(1) and step(10) usually share one spec


def packed_spec(advance: StepFn, control: Control, data: SimData, n_steps: int) -> PackedSpec:
    """The spec for stepping `data` by `n_steps` with `advance` (traced abstractly once, then cached).

    The packed leaves are those the step changes plus the staged command of `control`, which a
    command given between two steps writes.
    """
    leaves, treedef = jax.tree.flatten(data)
    key = (advance, control, treedef, n_steps, tuple((x.shape, x.dtype) for x in leaves))
    if key not in _SPECS:
        changed = changed_leaves(advance, data, n_steps)
        flags = stage_command(jax.tree.unflatten(treedef, [False] * len(leaves)), True, control)
        staged = jax.tree.leaves(flags)
        n = data.core.n_worlds
        with_axis = [x.ndim > 0 and x.shape[0] == n for x in leaves]
        packed = tuple((c or s) and w for c, s, w in zip(changed, staged, with_axis, strict=True))
        loose = tuple(c and not w for c, w in zip(changed, with_axis, strict=True))
        fields = (treedef, packed, loose, layout_of([x for x, p in zip(leaves, packed, strict=True) if p], n))
        _SPECS[key] = _DISTINCT.setdefault(fields, PackedSpec(*fields))
    return _SPECS[key]


@functools.cache
def compile_packed_step(advance: StepFn, control: Control) -> Any:  # noqa: ANN401
    """Jitted `(buffers, loose, base, cmd, *, spec, n_steps) -> (buffers, loose)`.

    `base` is the `SimData` whose packed and loose leaves are stale and replaced by `buffers` and
    `loose`; `cmd` (an array of the staged command's shape, or None) is staged before stepping.
    """

    @functools.partial(jax.jit, static_argnames=("spec", "n_steps"))
    def packed_step(
        buffers: Buffers,
        loose: list[jax.Array],
        base: SimData,
        cmd: jax.Array | np.ndarray | None,
        spec: PackedSpec,
        n_steps: int,
    ) -> tuple[Buffers, list[jax.Array]]:
        data = spec.join(base, jax.tree.leaves(unpack(spec.layout, buffers)), loose)
        if cmd is not None:
            data = stage_command(data, cmd.astype(data.states.pos.dtype), control)
        return spec.split(advance(data, n_steps))

    return packed_step


@functools.partial(jax.jit, static_argnames="spec")
def split(data: SimData, spec: PackedSpec) -> tuple[Buffers, list[jax.Array]]:
    """`spec.split` as a compiled call: enter the packed form."""
    return spec.split(data)


@functools.partial(jax.jit, static_argnames="spec")
def _unpack_leaves(buffers: Buffers, spec: PackedSpec) -> list[jax.Array]:
    return jax.tree.leaves(unpack(spec.layout, buffers))


def join(spec: PackedSpec, base: SimData, buffers: Buffers, loose: list[jax.Array]) -> SimData:
    """Leave the packed form: `base` with the leaves the buffers and `loose` hold."""
    return spec.join(base, _unpack_leaves(buffers, spec), loose)
