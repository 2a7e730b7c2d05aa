"""The persistent JAX compilation cache train.py uses by default, one directory per host and JAX version.

Set before JAX is imported, through JAX's own environment variables, so a user's setting wins:
`JAX_COMPILATION_CACHE_DIR` picks another directory and `CRAZYFLOW_JAX_CACHE=off` turns it off.
"""

from __future__ import annotations

import hashlib
import os
import platform
from importlib.metadata import version
from pathlib import Path

#: Environment variable that turns the cache off when set to "off" (or "0", "false").
SWITCH = "CRAZYFLOW_JAX_CACHE"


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
    """Point JAX's persistent cache at `default_cache_dir()` unless the user chose otherwise; the directory used."""
    if os.environ.get(SWITCH, "").lower() in ("off", "0", "false"):
        return None
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(default_cache_dir()))
    # Every compile of a training run takes a second or more on a CPU; smaller ones are not worth a file.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
