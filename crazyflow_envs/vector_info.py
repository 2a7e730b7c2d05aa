"""Gymnasium's vector-info convention at the edge of the batched env.

`gymnasium.vector.SyncVectorEnv` gives every info key `k` a boolean mask `_k` of shape
(num_envs,), at every level of nested dicts, saying which envs report `k`; with SAME_STEP
autoreset, a step where some env ended has `final_obs`, an object array holding each ended env's
own observation (None elsewhere), and `final_info`, the ended envs' step infos masked by the ended
envs (a step where none ended has neither). The
batched env computes its info for every world at once, so one mask serves every key of a level:
it is shared, read-only, and costs no copy per key.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import concatenate, create_empty_array


def add_masks(info: dict[str, Any], mask: Any) -> dict[str, Any]:  # noqa: ANN401
    """`info` with `mask` as the `_key` entry of every key, nested dicts included."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        out[key] = add_masks(value, mask) if isinstance(value, dict) else value
        out[f"_{key}"] = mask
    return out


def without_masks(info: dict[str, Any]) -> dict[str, Any]:
    """The entries of one level of `info` that are not the `_key` mask of another entry."""
    return {k: v for k, v in info.items() if not (k.startswith("_") and k[1:] in info)}


def per_env(batch: Any, mask: np.ndarray) -> np.ndarray:  # noqa: ANN401
    """Object array of `len(mask)`: env i's entry of `batch` (an array or dict of arrays) where `mask[i]`, else None."""
    out = np.empty(len(mask), dtype=object)  # None everywhere
    idx = np.flatnonzero(mask)
    if not idx.size:
        return out
    # One gather per key, then rows as views of it: a SAME_STEP step that ends every one of 1024
    # envs builds 1024 dicts in about 2 ms on the 2-core CPU (indexing each entry took twice that).
    if isinstance(batch, dict):
        keys = list(batch)
        rows = (dict(zip(keys, vals, strict=True)) for vals in zip(*[list(batch[k][idx]) for k in keys], strict=True))
    else:
        rows = iter(batch[idx])
    for i, row in zip(idx.tolist(), rows, strict=False):
        out[i] = row
    return out


def strip_masks(info: dict[str, Any]) -> dict[str, Any]:
    """`info` without any mask, at every level (the form of a single env's info)."""
    return {k: strip_masks(v) if isinstance(v, dict) else v for k, v in without_masks(info).items()}


def stacked_final_obs(info: dict[str, Any], space: spaces.Space) -> np.ndarray | dict:
    """SAME_STEP's per-env `final_obs` as one batch of `space` observations; rows of envs without one are filler."""
    final, ended = info["final_obs"], np.asarray(info["_final_obs"])
    filler = create_empty_array(space, 1)
    items = [final[i] if ended[i] else _first_of(filler) for i in range(len(ended))]
    return concatenate(space, items, create_empty_array(space, len(ended)))


def _first_of(batch: Any) -> Any:  # noqa: ANN401
    return {k: _first_of(v) for k, v in batch.items()} if isinstance(batch, dict) else batch[0]


def per_env_lists(tree: Any) -> Any:  # noqa: ANN401
    """`tree` with every object array (such as `final_obs`) turned into a list: its entries become pytree leaves."""

    def expand(x: Any) -> Any:  # noqa: ANN401
        return list(x) if isinstance(x, np.ndarray) and x.dtype == object else x

    return jax.tree.map(expand, tree)


def read_only(mask: Any) -> Any:  # noqa: ANN401
    """A NumPy mask made read-only (it is shared by every key of a level); JAX arrays are immutable anyway."""
    if isinstance(mask, np.ndarray):
        mask.flags.writeable = False
    return mask


def gym_info(info: dict[str, Any], present: Any) -> dict[str, Any]:  # noqa: ANN401
    """The batched step's `info` in Gymnasium's vector form, given `present` (`core.info_mask`)."""
    present = read_only(present)
    if "final_info" not in info:
        return add_masks(info, present)
    ended = read_only(np.asarray(info["_final_info"]))
    top = {k: v for k, v in info.items() if k not in ("final_obs", "_final_obs", "final_info", "_final_info")}
    if not ended.any():  # as SyncVectorEnv: no `final_*` keys in a step where no env ended
        return add_masks(top, present)
    return add_masks(top, present) | {
        "final_obs": per_env(info["final_obs"], ended),
        "_final_obs": ended,
        "final_info": add_masks(info["final_info"], ended),
        "_final_info": ended,
    }
