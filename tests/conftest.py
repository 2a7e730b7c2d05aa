"""Shared test setup: a persistent JAX compilation cache so repeated runs skip recompiling."""

from __future__ import annotations

import gc
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import pytest  # noqa: E402

from agents.jax_cache import host_key  # noqa: E402

_ROOT = Path(os.environ.get("JAX_CACHE_DIR", Path(__file__).resolve().parent.parent / ".jax_cache"))
_CACHE = _ROOT / host_key()  # the key train.py's default cache uses too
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
