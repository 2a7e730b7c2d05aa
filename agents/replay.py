"""SAC/TD3 replay buffers on disk: only the filled part is written, and loading restores the full capacity.

SB3 pickles the whole preallocated buffer, so a 30k-step SAC run with `buffer_size: 1000000` wrote
156 MB of which 95 % were zeros. A buffer of N transitions of a D-dim float32 observation and
A-dim action takes N * (2 D + A + 3) * 4 bytes in memory and on disk: SB3 stores the next
observation separately, because its one-array layout (`optimize_memory_usage`) cannot mark
time-limit truncations. For the ReachPos recipe (D = 16, A = 4) that is 156 B per transition.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.save_util import save_to_pkl

#: The per-step arrays of SB3's `ReplayBuffer`, each (buffer_size, n_envs, ...).
_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_replay_buffer(model: Any, path: Path) -> None:  # noqa: ANN401
    """Write `model.replay_buffer` with only its filled rows (all of them once it has wrapped around)."""
    buffer = model.replay_buffer
    trimmed = copy.copy(buffer)  # shallow: the arrays below are views, nothing is copied in memory
    if not buffer.full:
        for name in _ARRAYS:
            if getattr(buffer, name, None) is not None:
                setattr(trimmed, name, getattr(buffer, name)[: buffer.pos])
    save_to_pkl(str(path), trimmed)


def load_replay_buffer(model: Any, path: Path) -> int:  # noqa: ANN401
    """Load a buffer written by `save_replay_buffer` into `model`, grown back to its capacity; transitions loaded."""
    model.load_replay_buffer(str(path))
    buffer = model.replay_buffer
    for name in _ARRAYS:
        saved = getattr(buffer, name, None)
        if saved is not None and len(saved) < buffer.buffer_size:
            grown = np.zeros((buffer.buffer_size, *saved.shape[1:]), dtype=saved.dtype)
            grown[: len(saved)] = saved
            setattr(buffer, name, grown)
    return int(buffer.size() * buffer.n_envs)  # size() counts steps of all envs
