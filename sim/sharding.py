"""Shard the world axis of the sim's data over several devices.

Worlds never interact, so the step needs no communication between devices: `jit` partitions it
along the world axis once the inputs are sharded, and the outputs stay sharded. The only
cross-world operation in the step is the `any(due)` that gates a slow controller, a one-bit
all-reduce.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from sim.config import ConfigError

WORLD_AXIS = "worlds"

#: With `devices=None`, a CPU sim spreads its worlds over the CPU devices (one per core,
#: `sim/host.py`) so that each holds at least this many drones: 1024 drones on two cores gained
#: 1.4-1.6x (BENCHMARKS.md, "Both cores"); smaller shards gain less than the partitioning costs,
#: and small sims stay on one device, where the packed step serves them.
AUTO_SHARD_MIN_DRONES = 512


def auto_devices(available: list[jax.Device], platform: str, n_worlds: int, n_drones: int) -> list[jax.Device]:
    """The devices of `devices=None`: one, or on the CPU as many as split the worlds evenly.

    The most CPU devices whose shards hold at least `AUTO_SHARD_MIN_DRONES` drones each and divide
    `n_worlds` evenly; one device elsewhere or when no such split exists.
    """
    if platform != "cpu":
        return available[:1]
    most = min(len(available), n_worlds * n_drones // AUTO_SHARD_MIN_DRONES)
    k = next((k for k in range(most, 1, -1) if n_worlds % k == 0), 1)
    return available[:k]


def select_devices(
    devices: int | Sequence[jax.Device] | None, platform: str, n_worlds: int, n_drones: int = 1
) -> list[jax.Device]:
    """The devices to use: the first `devices` of `platform`, the given list, or `auto_devices` for None."""
    available = jax.devices(platform)
    if devices is None:
        chosen = auto_devices(available, platform, n_worlds, n_drones)
    elif isinstance(devices, bool):
        raise ConfigError(f"devices must be None, a positive int or a list of jax.Device, got {devices!r}")
    elif isinstance(devices, int):
        if not 1 <= devices <= len(available):
            raise ConfigError(f"devices={devices} must be between 1 and the {len(available)} {platform} devices here")
        chosen = available[:devices]
    else:
        chosen = list(devices)
        if not chosen or not all(isinstance(d, jax.Device) for d in chosen):
            raise ConfigError(f"devices must be a non-empty list of jax.Device, got {devices!r}")
        if len(set(chosen)) != len(chosen):
            raise ConfigError("devices lists a device twice")
    if n_worlds % len(chosen):
        raise ConfigError(f"n_worlds={n_worlds} must divide evenly over {len(chosen)} devices")
    return chosen


def world_sharding(devices: Sequence[jax.Device]) -> tuple[NamedSharding, NamedSharding]:
    """(sharding of arrays with a leading world axis, replicated sharding) over `devices`."""
    mesh = Mesh(list(devices), (WORLD_AXIS,))
    return NamedSharding(mesh, PartitionSpec(WORLD_AXIS)), NamedSharding(mesh, PartitionSpec())


def place(tree: Any, n_worlds: int, devices: Sequence[jax.Device]) -> Any:  # noqa: ANN401
    """Put `tree` on `devices`: leaves whose first axis is the world axis are split, others replicated."""
    if len(devices) == 1:
        return jax.device_put(tree, devices[0])
    split, replicated = world_sharding(devices)

    def put(leaf: Any) -> Any:  # noqa: ANN401
        shape = getattr(leaf, "shape", ())
        return jax.device_put(leaf, split if len(shape) >= 1 and shape[0] == n_worlds else replicated)

    return jax.tree.map(put, tree)
