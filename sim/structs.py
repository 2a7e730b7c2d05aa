"""Frozen dataclasses that are JAX pytrees, the building block of all simulator data."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def _replace(self: T, **changes: Any) -> T:  # noqa: ANN401
    """Return a copy with the given fields replaced (dataclasses.replace)."""
    return dataclasses.replace(self, **changes)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Make `cls` a frozen dataclass registered as a pytree, with a `.replace(**fields)` method.

    Fields marked ``static_field()`` are part of the tree structure (compile-time constants);
    every other field is a leaf (an array, or None when a feature is unused).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    cls.replace = _replace  # type: ignore[attr-defined]
    return jax.tree_util.register_dataclass(cls)


def static_field(**kwargs: Any) -> Any:  # noqa: ANN401
    """A dataclass field that JAX treats as static metadata instead of an array leaf."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def changed_leaves(fn: Callable[[Any, int], Any], tree: Any, n_steps: int) -> tuple[bool, ...]:  # noqa: ANN401
    """Per leaf of `tree`: does `fn(tree, n_steps)` hand back a new array (traced abstractly; nothing runs)."""
    mask: list[bool] = []

    def probe(t: Any) -> None:  # noqa: ANN401
        new = jax.tree.leaves(fn(t, n_steps))
        mask.extend(a is not b for a, b in zip(new, jax.tree.leaves(t), strict=True))

    jax.eval_shape(probe, tree)
    return tuple(mask)
