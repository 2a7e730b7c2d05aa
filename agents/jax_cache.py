"""The JAX settings train.py applies: a persistent compilation cache, no GPU autotuning, no GPU preallocation.

Set before JAX is imported, through JAX's own environment variables, so a user's setting wins:
`JAX_COMPILATION_CACHE_DIR` picks another cache directory and `CRAZYFLOW_JAX_CACHE=off` turns the
cache off (and with it the quieter C++ log, `TF_CPP_MIN_LOG_LEVEL=3`, that the cache's loads need);
`XLA_FLAGS` with its own `--xla_gpu_autotune_level` (or `CRAZYFLOW_GPU_AUTOTUNE=on`) keeps XLA's
autotuning; `XLA_PYTHON_CLIENT_PREALLOCATE=true` keeps JAX's preallocation.
"""

from __future__ import annotations

import hashlib
import os
import platform
from importlib.metadata import version
from pathlib import Path

#: Environment variable that turns the cache off when set to "off" (or "0", "false").
SWITCH = "CRAZYFLOW_JAX_CACHE"
#: Environment variable that keeps XLA's GPU autotuning when set to "on" (or "1", "true").
AUTOTUNE_SWITCH = "CRAZYFLOW_GPU_AUTOTUNE"


def host_key() -> str:
    """A name for this CPU and JAX version: the cache's subdirectory.

    XLA:CPU executables compiled on a host with other CPU features load with only a warning that
    they may crash (SIGILL), so each host gets its own entries.
    """
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        flags = platform.processor()
    return hashlib.sha1(f"{platform.machine()} {flags} {version('jax')}".encode()).hexdigest()[:12]


def default_cache_dir() -> Path:
    """`$XDG_CACHE_HOME/crazyflow_envs/jax/<host key>` (`~/.cache` when XDG_CACHE_HOME is unset)."""
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return root / "crazyflow_envs" / "jax" / host_key()


def configure_compilation_cache() -> Path | None:
    """Point JAX's persistent cache at `default_cache_dir()` unless the user chose otherwise; the directory used.

    With the cache on, XLA's C++ log is also kept to fatal messages (`TF_CPP_MIN_LOG_LEVEL=3`, unless
    set): see the comment below.
    """
    if os.environ.get(SWITCH, "").lower() in ("off", "0", "false"):
        return None
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(default_cache_dir()))
    # Every compile of a training run takes a second or more on a CPU; smaller ones are not worth a file.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    # On CPUs whose LLVM tuning flags (+prefer-no-gather, +prefer-no-scatter) XLA's loader mistakes
    # for missing instructions, every executable read from the cache logs two C++ ERROR lines of
    # a few kilobytes about a possible SIGILL, then loads and runs (jax-ml/jax#38445,
    # openxla/xla#44565). Entries are per host here (`host_key`), so the check is moot: XLA's C++
    # log shows fatal messages only, unless the user set TF_CPP_MIN_LOG_LEVEL. Errors still raise.
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])


def configure_gpu_autotune() -> bool:
    """Turn XLA's GPU autotuning off (`--xla_gpu_autotune_level=0`) unless the user chose; whether it is off.

    Autotuning times candidate kernels for each matrix product while compiling; it only picks
    which kernel computes a product (results agree to rounding). For the agents' small networks it
    took 2.2 s of a 7.8 s first iteration on an H100 and changed the training rate by 0-6 %
    (BENCHMARKS.md, "Fourteenth session"). Long runs of large networks may want it back:
    `CRAZYFLOW_GPU_AUTOTUNE=on`. No effect on a CPU.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_gpu_autotune_level" in flags or os.environ.get(AUTOTUNE_SWITCH, "").lower() in ("on", "1", "true"):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --xla_gpu_autotune_level=0".strip()
    return True


def configure_gpu_memory() -> bool:
    """Allocate GPU memory as needed instead of JAX's 75 % of the card up front, unless the user chose; whether set.

    Reserving 75 % of an H200 (105 GB) took 1.5-2 s of every training process's start, and the
    training ran at the same speed without it (BENCHMARKS.md, "Fifteenth session"); other
    processes can share the card too. `XLA_PYTHON_CLIENT_PREALLOCATE=true` keeps the reservation.
    No effect on a CPU.
    """
    if "XLA_PYTHON_CLIENT_PREALLOCATE" in os.environ:
        return False
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    return True
