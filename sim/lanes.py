"""Lanes: the per-component layout of the fused GPU kernel, derived from the array functions.

The simulator's models, integrators and controller laws are written once, as array functions with
the components last (`(..., 3)` vectors, `(..., 3, 3)` matrices, any leading batch axes): the XLA
step runs them as they are. The fused GPU kernel (`sim/fused.py`) keeps each component of a
drone's state in a register instead, so it needs every vector as a tuple of arrays, one per
component: *lanes* (`Vec`; a matrix is a tuple of rows, `Mat`, `m[i][j]` being entry (i, j)).
`lane_form(fn)` turns an array function into that form, from its traced program, and the adapters
`split` / `stack` / `to_lanes` / `from_lanes` convert values between the two layouts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

Vec = tuple[jax.Array, ...]
Mat = tuple[Vec, ...]


# Adapters between arrays and lanes ----------------------------------------------------------------

#: Fields that hold a matrix per drone (split over their last two axes) or a single value per drone
#: (not split). Every other field is a vector, split over its last axis.
MATRIX_FIELDS = frozenset({"J", "J_inv", "drag_matrix"})
SCALAR_FIELDS = frozenset({"crashed"})


def split(x: jax.Array | None, rank: int = 1) -> Any:  # noqa: ANN401
    """Lanes of an array: rank 1 splits the last axis into a `Vec`, rank 2 the last two into a `Mat`."""
    if x is None or rank == 0:
        return x
    if rank == 1:
        return tuple(x[..., i] for i in range(x.shape[-1]))
    return tuple(split(x[..., i, :], rank - 1) for i in range(x.shape[-2]))


def stack(v: Any) -> Any:  # noqa: ANN401
    """The array of lanes: a `Vec` becomes (..., k), a `Mat` (..., n, k); an array stays as it is."""
    if not isinstance(v, tuple):
        return v
    if isinstance(v[0], tuple):
        return jnp.stack([stack(row) for row in v], axis=-2)
    return jnp.stack(jnp.broadcast_arrays(*v), axis=-1)


def _rank(name: str) -> int:
    return 2 if name in MATRIX_FIELDS else 0 if name in SCALAR_FIELDS else 1


def to_lanes(x: Any) -> Any:  # noqa: ANN401
    """An argument in lane form: arrays split over their last axis, simulator dataclasses field by field.

    Anything else (None, Python numbers, controller gains) passes through unchanged.
    """
    if isinstance(x, np.ndarray):
        x = jnp.asarray(x)
    if isinstance(x, jax.Array):
        return split(x)
    if dataclasses.is_dataclass(x) and _is_tree(x):
        return x.replace(**{f.name: split(getattr(x, f.name), _rank(f.name)) for f in _leaf_fields(x)})
    return x


def from_lanes(v: Any) -> Any:  # noqa: ANN401
    """The inverse of `to_lanes` for a result: a `Vec`/`Mat` or a simulator dataclass of them."""
    if dataclasses.is_dataclass(v) and _is_tree(v):
        return v.replace(**{f.name: stack(getattr(v, f.name)) for f in _leaf_fields(v)})
    return stack(v)


def _is_tree(x: object) -> bool:
    return hasattr(x, "replace") and not isinstance(x, type)


def _leaf_fields(x: object) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(x) if not f.metadata.get("static")]


# The lane form of an array function ---------------------------------------------------------------
#
# `lane_form(fn)` derives the per-component form of any function written on arrays: it traces `fn`
# once for a single drone (arrays of the lanes' component shapes, no batch axes) and evaluates the
# resulting jaxpr on lanes. Every value of the trace is held as an integer array of the value's
# shape whose entries point into a pool of lanes (and constants): a `(3,)` value is three lanes, a
# `(3, 3)` value nine. Slices, stacks, broadcasts and reductions over component axes only move those
# pointers, and every elementwise primitive is bound once per entry. The arithmetic is therefore the
# array form's, operation for operation, with no copy of it to keep in step.

#: Primitives that act entry by entry (their operands broadcast to one shape).
ELEMENTWISE = frozenset(
    """abs acos acosh add and asin asinh atan atan2 atanh bitcast_convert_type cbrt ceil clamp
    convert_element_type copy copy_p cos cosh div eq erf erf_inv exp exp2 expm1 floor ge gt imag
    integer_pow is_finite le log log1p logistic lt max min mul ne neg nextafter not or pow real
    reduce_precision rem round rsqrt select_n shift_left shift_right_arithmetic shift_right_logical
    sign sin sinh sqrt square sub tan tanh xor""".split()
)
#: Reductions over component axes, and the binary primitive each one folds with.
_REDUCERS = {"reduce_sum": lax.add_p, "reduce_max": lax.max_p, "reduce_min": lax.min_p, "reduce_and": lax.and_p,
             "reduce_or": lax.or_p, "reduce_prod": lax.mul_p}  # fmt: skip
_CALLS = ("jaxpr", "call_jaxpr", "fun_jaxpr")  # where call-like primitives keep their body


class _Pool(list):
    """The lanes and constants of one evaluation; a value is an integer array of indices into it."""

    batch: tuple[int, ...] = ()  # the shape of every lane

    def put(self, x: Any) -> int:  # noqa: ANN401
        self.append(x)
        return len(self) - 1

    def value(self, shape: tuple[int, ...], items: Callable[[tuple[int, ...]], Any]) -> np.ndarray:
        """A value of `shape` whose entry at each index is `items(index)`."""
        out = np.empty(shape, dtype=np.int64)
        for idx in np.ndindex(shape):
            out[idx] = self.put(items(idx))
        return out

    def lanes_of(self, x: Any) -> np.ndarray:  # noqa: ANN401
        """A lane-tree leaf (a lane, a `Vec`, a `Mat`) as a value."""
        if isinstance(x, tuple):
            return np.stack([self.lanes_of(e) for e in x])
        return np.asarray(self.put(x))

    def constant(self, c: Any) -> np.ndarray:  # noqa: ANN401
        arr = np.asarray(c)
        return self.value(arr.shape, lambda idx: arr[idx])


@functools.cache
def _host() -> jax.Device | None:
    """The CPU device that folds constants (None where JAX_PLATFORMS leaves no CPU: the default device)."""
    try:
        return jax.devices("cpu")[0]
    except RuntimeError:
        return None


def _bind(prim: Any, params: dict, entries: Sequence[Any]) -> Any:  # noqa: ANN401
    """`prim` on one entry per operand: lanes (JAX arrays) or constants (NumPy), broadcast to the lanes' shape.

    An operation on constants alone is folded here, at trace time, on the CPU: on a GPU each fold
    would be a transfer there and back, and each new kind of fold a program compiled for the card
    (about 1 s of the fused kernel's trace on an H100; BENCHMARKS.md, "Fifteenth session").
    """
    if not any(isinstance(e, jax.Array) for e in entries):
        with jax.ensure_compile_time_eval(), jax.default_device(_host()):
            return np.asarray(prim.bind(*(jax.device_put(e, _host()) for e in entries), **params))[()]
    shape = max((np.shape(e) for e in entries), key=len)
    return prim.bind(*(e if np.shape(e) == shape else jax.lax.broadcast(e, shape) for e in entries), **params)


def _apply(pool: _Pool, eqn: Any, ins: list[np.ndarray]) -> list[np.ndarray]:  # noqa: ANN401
    name, params = eqn.primitive.name, eqn.params
    if name in ELEMENTWISE:
        operands = np.broadcast_arrays(*ins)
        shape = operands[0].shape
        return [pool.value(shape, lambda idx: _bind(eqn.primitive, params, [pool[x[idx]] for x in operands]))]
    if name in _REDUCERS:
        x, axes, fold = ins[0], tuple(params["axes"]), _REDUCERS[name]
        kept = [a for a in range(x.ndim) if a not in axes]
        moved = np.transpose(x, kept + list(axes)).reshape([x.shape[a] for a in kept] + [-1])

        def reduce(idx: tuple[int, ...]) -> Any:  # noqa: ANN401
            acc = pool[moved[idx][0]]
            for i in moved[idx][1:]:
                acc = _bind(fold, {}, [acc, pool[i]])
            return acc

        return [pool.value(moved.shape[:-1], reduce)]
    if name == "slice":
        strides = params["strides"] or (1,) * len(params["start_indices"])
        index = tuple(
            slice(a, b, s) for a, b, s in zip(params["start_indices"], params["limit_indices"], strides, strict=True)
        )
        return [ins[0][index]]
    if name == "squeeze":
        return [np.squeeze(ins[0], axis=tuple(params["dimensions"]))]
    if name == "broadcast_in_dim":
        shape, dims = tuple(params["shape"]), tuple(params["broadcast_dimensions"])
        x = ins[0].reshape([ins[0].shape[dims.index(i)] if i in dims else 1 for i in range(len(shape))])
        return [np.broadcast_to(x, shape)]
    if name == "reshape":
        return [ins[0].reshape(params["new_sizes"])]
    if name == "transpose":
        return [np.transpose(ins[0], params["permutation"])]
    if name == "concatenate":
        return [np.concatenate(ins, axis=params["dimension"])]
    if name == "stack":
        return [np.stack(ins, axis=params["axis"])]
    if name == "split":
        return list(np.split(ins[0], np.cumsum(params["sizes"])[:-1], axis=params["axis"]))
    if name == "scan":
        return _loop(pool, params, ins)
    for key in _CALLS:
        if key in params:
            jaxpr, consts = _closed(params[key])
            return _evaluate(pool, jaxpr, [pool.constant(c) for c in consts], ins)
    raise NotImplementedError(f"sim.lanes.lane_form: no lane rule for the primitive {name!r}")


def _closed(jaxpr: Any) -> tuple[Any, Sequence]:  # noqa: ANN401
    """A sub-jaxpr parameter as (jaxpr, consts), whether it is closed or open."""
    return (jaxpr.jaxpr, jaxpr.consts) if hasattr(jaxpr, "consts") else (jaxpr, ())


def _loop(pool: _Pool, params: dict, ins: list[np.ndarray]) -> list[np.ndarray]:
    """A `scan` without inputs (a `fori_loop`) as a loop over the lanes of its carry."""
    # Counted from the body, not read from `num_consts`/`num_carry`: jax 0.11 dropped `num_consts`.
    body, body_consts = _closed(params["jaxpr"])
    n_carry = len(body.outvars)
    if len(body.invars) != len(ins) or params.get("num_carry", n_carry) != n_carry or params.get("reverse", False):
        raise NotImplementedError("sim.lanes.lane_form: only a forward scan without xs (a fori_loop) has a lane rule")
    consts, carry = ins[: len(ins) - n_carry], ins[len(ins) - n_carry :]
    shapes = [c.shape for c in carry]

    # Floating-point entries that are constants (a zero sum, a zero derivative) travel as lanes; the
    # counter stays a scalar.
    def carried(x: Any, like: Any) -> jax.Array:  # noqa: ANN401
        x = jnp.asarray(x, like.dtype)
        return jnp.broadcast_to(x, pool.batch) if jnp.issubdtype(x.dtype, jnp.floating) else x

    init = [jnp.asarray(pool[i]) for c in carry for i in c.flat]
    init = [carried(x, x) for x in init]

    def run(flat: list[jax.Array]) -> list[jax.Array]:
        values, at = [], 0
        for shape in shapes:
            n = math.prod(shape)
            values.append(np.asarray([pool.put(x) for x in flat[at : at + n]], np.int64).reshape(shape))
            at += n
        outs = _evaluate(pool, body, [pool.constant(c) for c in body_consts], [*consts, *values])
        return [carried(pool[i], like) for i, like in zip((i for out in outs for i in out.flat), init, strict=True)]

    final = jax.lax.fori_loop(0, params["length"], lambda _, flat: run(flat), init)
    lanes = iter(final)
    return [pool.value(shape, lambda _: next(lanes)) for shape in shapes]


def _evaluate(pool: _Pool, jaxpr: Any, consts: list[np.ndarray], args: list[np.ndarray]) -> list[np.ndarray]:  # noqa: ANN401
    env: dict[Any, np.ndarray] = {}

    def read(v: Any) -> np.ndarray:  # noqa: ANN401
        return pool.constant(v.val) if hasattr(v, "val") else env[v]

    env.update(zip(jaxpr.constvars, consts, strict=True))
    env.update(zip(jaxpr.invars, args, strict=True))
    for eqn in jaxpr.eqns:
        env.update(zip(eqn.outvars, _apply(pool, eqn, [read(v) for v in eqn.invars]), strict=True))
    return [read(v) for v in jaxpr.outvars]


def _is_lane_leaf(x: object) -> bool:
    return isinstance(x, tuple)


def lane_form(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The per-component form of `fn`, a function written on arrays with the components last.

    `lane_form(fn)(*args, **kwargs)` takes `fn`'s positional arguments in lane form (a lane, a
    `Vec`, a `Mat`, or dataclasses of them: `SimState`, `SimParams`) and returns its result in lane
    form; keyword arguments (controller gains, rates) pass through to `fn` unchanged. `fn` is traced
    for one drone and its jaxpr evaluated lane by lane, so the fused kernel runs the very arithmetic
    the XLA step runs.
    """
    traced: dict[tuple, tuple] = {}

    @functools.wraps(fn)
    def lanes(*args: Any, **kwargs: Any) -> Any:  # noqa: ANN401
        leaves, treedef = jax.tree.flatten(list(args), is_leaf=_is_lane_leaf)
        pool = _Pool()
        values = [pool.lanes_of(leaf) for leaf in leaves]
        batch = pool.batch = jnp.shape(pool[0])
        avals = [jax.ShapeDtypeStruct(v.shape, jnp.result_type(pool[v.flat[0]])) for v in values]

        key = (treedef, tuple((a.shape, a.dtype) for a in avals), tuple(sorted(kwargs.items())))
        if key not in traced:  # the fused step traces its body several times: trace `fn` once

            def flat_fn(*flat: jax.Array) -> Any:  # noqa: ANN401
                return fn(*jax.tree.unflatten(treedef, list(flat)), **kwargs)

            traced[key] = jax.make_jaxpr(flat_fn, return_shape=True)(*avals)
        closed, out_shape = traced[key]
        outs = _evaluate(pool, closed.jaxpr, [pool.constant(c) for c in closed.consts], values)

        def to_lanes(x: np.ndarray, dtype: Any) -> Any:  # noqa: ANN401
            if x.ndim == 0:
                return jnp.broadcast_to(jnp.asarray(pool[int(x)], dtype), batch)
            return tuple(to_lanes(x[i], dtype) for i in range(x.shape[0]))

        out_leaves, out_def = jax.tree.flatten(out_shape)
        return out_def.unflatten([to_lanes(x, like.dtype) for x, like in zip(outs, out_leaves, strict=True)])

    return lanes
