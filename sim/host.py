"""One JAX device per CPU core, so that a batch of worlds runs on every core of the host.

XLA's CPU backend runs the step's small per-world loops on one thread: at 4096 worlds on a
2-core machine the second core added about 10 % (BENCHMARKS.md, "Both cores"). Split into one
device per core, the same step runs sharded over the world axis (`sim/sharding.py`), each
device's share on its own core: 1.6 to 1.8x at 4096 worlds there. The split must be requested
before JAX creates its CPU backend, so `import sim` requests it (through `XLA_FLAGS`) unless:

- `XLA_FLAGS` already sets `--xla_force_host_platform_device_count` (yours wins);
- `CRAZYFLOW_CPU_DEVICES` is set: that many devices (`1` turns the split off);
- JAX's backends already exist (something ran a JAX computation before `import sim`).

Arrays you create keep landing on CPU device 0 as before; only a `Sim` large enough to gain
(shards of at least `sim.sharding.AUTO_SHARD_MIN_DRONES` drones) spreads its worlds over them.
"""

from __future__ import annotations

import os

ENV_VAR = "CRAZYFLOW_CPU_DEVICES"
_FLAG = "--xla_force_host_platform_device_count"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def split_host_cpu() -> int | None:
    """Ask XLA for one CPU device per core (see the module text); the count asked for, or None."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG in flags:
        return None
    wanted = os.environ.get(ENV_VAR)
    try:
        n = _cores() if wanted is None else int(wanted)
    except ValueError:
        raise ValueError(f"{ENV_VAR} must be a positive integer, got {wanted!r}") from None
    if n < 1:
        raise ValueError(f"{ENV_VAR} must be a positive integer, got {wanted!r}")
    from jax._src import xla_bridge  # a private module: the only way to ask whether JAX has started

    if n == 1 or xla_bridge.backends_are_initialized():
        return None
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={n}".strip()
    return n
