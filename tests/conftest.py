"""Shared test setup: a persistent JAX compilation cache so repeated runs skip recompiling."""

from __future__ import annotations

import gc
import hashlib
import os
import platform
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import pytest  # noqa: E402


def _host_key() -> str:
    """A name for this CPU and JAX version: the cache's subdirectory.

    XLA:CPU executables compiled on a host with other CPU features load with only a warning that
    they may crash (SIGILL), so each host gets its own entries.
    """
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        flags = platform.processor()
    return hashlib.sha1(f"{platform.machine()} {flags} {jax.__version__}".encode()).hexdigest()[:12]


_ROOT = Path(os.environ.get("JAX_CACHE_DIR", Path(__file__).resolve().parent.parent / ".jax_cache"))
_CACHE = _ROOT / _host_key()
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
# Subprocesses (train.py runs, the sharding checks) read the same cache through the environment.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code():
    """Drop JAX's in-memory executables after each test module.

    Every compiled executable holds memory mappings for its code; a whole test session keeps
    thousands of them (Pallas' interpreter alone compiles hundreds) and reached the kernel's
    `vm.max_map_count` (65,530 here), after which XLA's CPU compiler segfaulted mid-run. Later
    modules recompile what they need, mostly from the persistent cache.
    """
    yield
    jax.clear_caches()
    gc.collect()
