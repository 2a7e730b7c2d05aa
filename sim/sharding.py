"""Shard the world axis of the sim's data over several devices.

Worlds never interact, so the step needs no communication between devices: a pipeline of
built-in stages runs on each device's worlds on their own (`per_shard`), any other is partitioned
by `jit` along the world axis with its controllers ungated (`sim.stages.SHARDED`), since the
gate's "is any world due" would be an all-reduce between the devices. The outputs stay sharded.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from sim.config import ConfigError
from sim.stages import SHARDED, StageFn, twin
from sim.state import SimData
from sim.structs import changed_leaves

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


def per_shard(advance: Callable[[Any, int], Any], devices: Sequence[jax.Device]) -> Callable[[Any, int], Any]:
    """`advance(data, n_steps)` run by each device on its own worlds (`jax.shard_map`), never talking.

    For pipelines of built-in stages, whose worlds are independent: under plain sharding the
    controller gates' "is any world due" becomes an all-reduce between the devices in every sim
    step, which deadlocked XLA's CPU runtime (`sim.stages.SHARDED`); here each device gates its
    own worlds. Only the leaves `advance` writes leave the map, so the rest keep their identity.
    """
    mesh = Mesh(list(devices), (WORLD_AXIS,))
    k = len(devices)

    def run(data: Any, n_steps: int) -> Any:  # noqa: ANN401
        n = data.core.n_worlds
        leaves, treedef = jax.tree.flatten(data)
        changed = changed_leaves(advance, data, n_steps)
        specs = [PartitionSpec(WORLD_AXIS) if x.ndim and x.shape[0] == n else PartitionSpec() for x in leaves]

        def local(*local_leaves: jax.Array) -> list[jax.Array]:
            d = jax.tree.unflatten(treedef, list(local_leaves))
            out = advance(d.replace(core=d.core.replace(n_worlds=n // k)), n_steps)
            return [x for x, c in zip(jax.tree.leaves(out), changed, strict=True) if c]

        out_specs = [sp for sp, c in zip(specs, changed, strict=True) if c]
        mapped = jax.shard_map(local, mesh=mesh, in_specs=tuple(specs), out_specs=out_specs, check_vma=False)
        new = iter(mapped(*leaves))
        return jax.tree.unflatten(treedef, [next(new) if c else x for x, c in zip(leaves, changed, strict=True)])

    return run


def shard_plan(
    stages: tuple[StageFn, ...], data: SimData, devices: Sequence[jax.Device]
) -> tuple[tuple[StageFn, ...], tuple[jax.Device, ...] | None]:
    """The stages to compile for `devices`, and the devices to step per shard (None: partition plainly).

    No gate may become an all-reduce between devices. With built-in stages only, each device
    steps its own worlds, gates included (measured 1.13x over ungated at 4096 worlds, state
    control); otherwise the built-in ones run ungated (their `SHARDED` twins). Pipelines without
    a gate stay plainly partitioned: shard_map cost so_rpy 12 %.
    """
    if len(devices) == 1 or not _has_gate(stages, data):
        return stages, None
    if all(twin(stage, SHARDED) is not None for stage in stages):
        return stages, tuple(devices)
    return tuple(twin(stage, SHARDED) or stage for stage in stages), None


def _has_gate(stages: tuple[StageFn, ...], data: SimData) -> bool:
    """Whether one sim step of `stages` branches on a traced condition (a gated controller)."""

    def one_step(d: SimData) -> SimData:
        for stage in stages:
            d = stage(d)
        return d

    return "cond" in _primitives(jax.make_jaxpr(one_step)(data).jaxpr)


def _primitives(jaxpr: Any) -> set[str]:  # noqa: ANN401
    """Names of the primitives in `jaxpr` and in the jaxprs nested in its equations."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for param in eqn.params.values():
            for sub in param if isinstance(param, (tuple, list)) else (param,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    names |= _primitives(inner)
    return names
