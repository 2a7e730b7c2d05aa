"""`Sim.step` for small batches: the leaves a step changes stay packed from one call to the next.

At a few drones a call of the compiled step costs what JAX charges per array, not its arithmetic:
about 2 us per array it returns and 0.25 us per argument on the 2-core CPU, and `Sim.step(1)` of
one world with attitude control returns 22 arrays (BENCHMARKS.md, "Latency"). Up to
`MAX_PACKED_DRONES` drones a `Sim` therefore keeps the leaves its step changes as one buffer per
dtype (`sim.packing`) between calls, hands the buffers from one step to the next, and cuts them
back into `SimData` only when `sim.data` is read. A command set through `Sim.*_control` rides
along as an argument of the next step instead of being moved to the device on its own.

`PackedCarry` is that carry, written once: `Sim` keeps its data in one, and the envs
(`crazyflow_envs/driver.py`) their whole state, with a step compiled by `packed_jit`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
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
    """Which leaves of a pytree (a `SimData`, an env's state) travel packed (a static argument of a packed step).

    Compared and hashed by identity: `packed_spec` hands out one object per distinct spec, so
    `Sim.step` can tell "same spec" with `is` and the jit cache lookup hashes no tuples.

    Attributes:
        treedef: structure of the tree.
        packed: per leaf, whether it lives in the buffers (it changes and has the world axis).
        loose: per leaf, whether it changes but has no world axis (the scalar MJX flag): such
            leaves travel as arrays of their own.
        layout: where the packed leaves sit in the buffers.
        key_impls: per leaf, the PRNG implementation of a typed-key leaf, else None. Loose keys
            travel as their raw key data: a typed key returned from a compiled call costs tens
            of microseconds of Python (building the key array) on every call.
    """

    treedef: Any
    packed: tuple[bool, ...]
    loose: tuple[bool, ...]
    layout: Layout
    key_impls: tuple[Any, ...]

    def split(self, data: Any) -> tuple[Buffers, list[jax.Array]]:  # noqa: ANN401
        """(buffers of the packed leaves, the loose leaves) of a tree of this spec; call inside `jax.jit`."""
        leaves = jax.tree.leaves(data)
        picked = [leaf for leaf, p in zip(leaves, self.packed, strict=True) if p]
        loose = [
            leaf if impl is None else jax.random.key_data(leaf)
            for leaf, lo, impl in zip(leaves, self.loose, self.key_impls, strict=True)
            if lo
        ]
        return pack(self.layout, picked), loose

    def unpacked(self, parts: tuple) -> Any:  # noqa: ANN401
        """The tree from `(buffers, loose, fixed)` parts; call inside `jax.jit`."""
        buffers, loose, fixed = parts
        return self.assemble(fixed, jax.tree.leaves(unpack(self.layout, buffers)), loose)

    def fixed(self, tree: Any) -> list[jax.Array]:  # noqa: ANN401
        """The leaves of `tree` that a step leaves as they are (neither packed nor loose)."""
        return [
            leaf for leaf, p, lo in zip(jax.tree.leaves(tree), self.packed, self.loose, strict=True) if not (p or lo)
        ]

    def assemble(self, fixed: list[jax.Array], packed: list[jax.Array], loose: list[jax.Array]) -> Any:  # noqa: ANN401
        """The tree from its fixed, packed and loose leaves."""
        it_fixed, it_packed, it_loose = iter(fixed), iter(packed), iter(loose)
        leaves = [
            next(it_packed) if p else _as_key(next(it_loose), impl) if lo else next(it_fixed)
            for p, lo, impl in zip(self.packed, self.loose, self.key_impls, strict=True)
        ]
        return jax.tree.unflatten(self.treedef, leaves)


def _as_key(leaf: jax.Array, impl: Any) -> jax.Array:  # noqa: ANN401
    return leaf if impl is None else jax.random.wrap_key_data(leaf, impl=impl)


def _key_impl(leaf: Any) -> Any:  # noqa: ANN401
    return jax.random.key_impl(leaf) if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key) else None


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
        staged = jax.tree.leaves(stage_command(jax.tree.unflatten(treedef, [False] * len(leaves)), True, control))
        _SPECS[key] = spec_of(data, changed, staged, data.core.n_worlds)
    return _SPECS[key]


def spec_of(tree: Any, changed: Sequence[bool], written: Sequence[bool], n_worlds: int) -> PackedSpec:  # noqa: ANN401
    """The spec of `tree` (any pytree) whose `changed` leaves a step returns anew.

    Changed leaves with the world axis first are packed, other changed leaves travel loose;
    `written` marks further leaves to pack (written between steps, such as a staged command).
    """
    leaves, treedef = jax.tree.flatten(tree)
    with_axis = [x.ndim > 0 and x.shape[0] == n_worlds for x in leaves]
    packed = tuple((c or s) and w for c, s, w in zip(changed, written, with_axis, strict=True))
    loose = tuple(c and not w for c, w in zip(changed, with_axis, strict=True))
    layout = layout_of([x for x, p in zip(leaves, packed, strict=True) if p], n_worlds)
    fields = (treedef, packed, loose, layout, tuple(_key_impl(x) for x in leaves))
    return _DISTINCT.setdefault(fields, PackedSpec(*fields))


def packed_jit(fn: Callable[..., tuple[Any, Any]], static_argnames: tuple[str, ...] = ()) -> Callable:
    """`jax.jit` of `fn(tree, *args, **static) -> (tree, out)` with the tree in packed form.

    The result takes `(parts, *args, spec=..., **static)`, where `parts` are a `PackedCarry`'s
    `(buffers, loose, fixed)` under `spec` (static), and returns `((buffers, loose), out)`.
    """

    @functools.partial(jax.jit, static_argnames=("spec", *static_argnames))
    def run(parts: tuple, *args: Any, spec: PackedSpec, **static: Any) -> tuple[tuple[Buffers, list], Any]:  # noqa: ANN401
        new, out = fn(spec.unpacked(parts), *args, **static)
        return spec.split(new), out

    return run


@functools.cache
def compile_packed_step(advance: StepFn, control: Control) -> Callable:
    """`packed_jit` of `advance`: `(parts, cmd, *, spec, n_steps) -> ((buffers, loose), None)`.

    `cmd` (an array of the staged command's shape, or None) is staged before stepping.
    """

    def step(data: SimData, cmd: jax.Array | np.ndarray | None, n_steps: int) -> tuple[SimData, None]:
        if cmd is not None:
            data = stage_command(data, cmd.astype(data.states.pos.dtype), control)
        return advance(data, n_steps), None

    return packed_jit(step, ("n_steps",))


@functools.partial(jax.jit, static_argnames="spec")
def split(data: Any, spec: PackedSpec) -> tuple[Buffers, list[jax.Array]]:  # noqa: ANN401
    """`spec.split` as a compiled call: enter the packed form."""
    return spec.split(data)


@functools.partial(jax.jit, static_argnames="spec")
def unpack_leaves(buffers: Buffers, spec: PackedSpec) -> list[jax.Array]:
    """The packed leaves of `spec` from its buffers, as a compiled call."""
    return jax.tree.leaves(unpack(spec.layout, buffers))


class PackedCarry:
    """A pytree that compiled steps hand to each other packed, cut back into the tree only when read.

    The one packed-carry mechanism: `Sim` carries its `SimData` in one, the envs their state.
    `parts(spec)` gives what a `packed_jit` function takes (packing the tree the first time),
    `update(spec, buffers, loose)` keeps what it returned, and reading `tree` unpacks (one
    compiled call) only if a step ran since. Assigning `tree` drops the packed form.
    """

    def __init__(self, tree: Any = None) -> None:  # noqa: ANN401
        self.tree = tree

    @property
    def tree(self) -> Any:  # noqa: ANN401
        """The carried pytree (None before one is assigned)."""
        if self._stale:
            spec, buffers, loose, fixed = self._packed
            self._tree = spec.assemble(fixed, unpack_leaves(buffers, spec), loose)
            self._stale = False  # the buffers stay valid: the next step starts from them
        return self._tree

    @tree.setter
    def tree(self, value: Any) -> None:  # noqa: ANN401
        self._tree = value
        self._packed: tuple | None = None  # (spec, buffers, loose, fixed) once packed
        self._stale = False  # whether the buffers are newer than `_tree`

    @property
    def is_packed(self) -> bool:
        """Whether the tree currently lives in buffers (a step ran on it, or `parts` packed it)."""
        return self._packed is not None

    def parts(self, spec: PackedSpec) -> tuple[Buffers, list[jax.Array], list[jax.Array]]:
        """`(buffers, loose, fixed)` of the tree under `spec`, packing it if it is not packed so."""
        if self._packed is not None and self._packed[0] is not spec:
            self.tree = self.tree  # unpack under the old spec
        if self._packed is None:
            buffers, loose = split(self._tree, spec)
            self._packed = (spec, buffers, loose, spec.fixed(self._tree))
        return self._packed[1:]

    def update(self, spec: PackedSpec, buffers: Buffers, loose: list[jax.Array]) -> None:
        """Keep a packed step's result; `spec` must be the one `parts` was called with."""
        self._packed, self._stale = (spec, buffers, loose, self._packed[3]), True
