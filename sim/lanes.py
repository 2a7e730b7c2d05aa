"""Arithmetic on components, the one form every model of the simulator is written in.

Each physical model, integrator and controller is written once, over *lanes*: a vector is a
tuple of arrays, one per component (`Vec`), a matrix a tuple of rows (`Mat`, `m[i][j]` is entry
(i, j)). Every lane has the batch shape, whatever it is. The fused GPU kernel (`sim/fused.py`)
runs these functions on lanes it loads from memory, one value per drone of its block; the XLA step
and the public array functions run the very same functions through the thin adapters at the
bottom of this module, which split a `(..., k)` array into k lanes and stack the results back.
XLA fuses the splits and stacks into the surrounding elementwise loop, so the adapters cost no
memory traffic.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sim.params import mixing_matrix

Vec = tuple[jax.Array, ...]
Mat = tuple[Vec, ...]

_MIX = mixing_matrix()  # (3, 4) rows roll, pitch, yaw; NumPy, so its entries are compile-time constants


def vsum(v: Sequence[jax.Array]) -> jax.Array:
    """Sum of the components, left to right."""
    out = v[0]
    for x in v[1:]:
        out = out + x
    return out


def dot(a: Vec, b: Vec) -> jax.Array:
    """Inner product a . b."""
    return vsum([x * y for x, y in zip(a, b, strict=True)])


def norm(v: Vec) -> jax.Array:
    """Euclidean norm |v|."""
    return jnp.sqrt(dot(v, v))


def unit(v: Vec) -> Vec:
    """V / |v|."""
    n = norm(v)
    return tuple(x / n for x in v)


def add(a: Vec, b: Vec) -> Vec:
    """A + b."""
    return tuple(x + y for x, y in zip(a, b, strict=True))


def scale(s: float | jax.Array, v: Vec) -> Vec:
    """S v."""
    return tuple(s * x for x in v)


def axpy(x: Vec, s: float | jax.Array, d: Vec) -> Vec:
    """X + s d."""
    return tuple(a + s * b for a, b in zip(x, d, strict=True))


def cross(a: Vec, b: Vec) -> Vec:
    """Cross product a x b of 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def matvec(m: Mat, v: Vec) -> Vec:
    """M v."""
    return tuple(vsum([m[i][j] * v[j] for j in range(len(v))]) for i in range(len(m)))


def matvec_t(m: Mat, v: Vec) -> Vec:
    """M^T v (world-to-body when M is body-to-world)."""
    return tuple(vsum([m[i][j] * v[i] for i in range(len(m))]) for j in range(len(m[0])))


def column(m: Mat, j: int) -> Vec:
    """Column j of M."""
    return tuple(row[j] for row in m)


def mix(row: int, per_motor: Vec) -> jax.Array:
    """sum_i M[row, i] x_i over the four motors, M the mixing matrix (rows roll, pitch, yaw)."""
    return vsum([float(_MIX[row, i]) * per_motor[i] for i in range(4)])


def mix_rows(per_axis: Vec) -> Vec:
    """Per-motor contributions sum_k M[k, i] x_k of (roll, pitch, yaw) terms x."""
    return tuple(vsum([float(_MIX[k, i]) * per_axis[k] for k in range(3)]) for i in range(4))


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


def on_arrays(
    fn: Callable[..., Any] | None = None, *, results: int = 1, ranks: Sequence[int] = ()
) -> Callable[..., Any]:
    """The array form of a function written on lanes: split its arguments, stack its results.

    `results` > 1 says that `fn` returns that many separate results (a tuple of them), each
    stacked on its own; `ranks[i]` = 2 marks positional argument i as a matrix. The lane function
    stays reachable as `.lanes`.
    """
    if fn is None:
        return functools.partial(on_arrays, results=results, ranks=tuple(ranks))

    def lanes_of(i: int, a: Any) -> Any:  # noqa: ANN401
        if i < len(ranks) and ranks[i] != 1 and a is not None:
            return split(jnp.asarray(a), ranks[i])
        return to_lanes(a)

    @functools.wraps(fn)
    def arrays(*args: Any, **kwargs: Any) -> Any:  # noqa: ANN401
        out = fn(*(lanes_of(i, a) for i, a in enumerate(args)), **{k: to_lanes(v) for k, v in kwargs.items()})
        return from_lanes(out) if results == 1 else tuple(from_lanes(o) for o in out)

    arrays.lanes = fn  # type: ignore[attr-defined]
    return arrays
