"""SAC/TD3 replay buffers are written by what they hold and load back at full capacity."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import SAC

from agents.replay import load_replay_buffer, save_replay_buffer


def _sac(buffer_size: int) -> SAC:
    return SAC("MlpPolicy", "Pendulum-v1", buffer_size=buffer_size, learning_starts=10**6, seed=0, device="cpu",
               policy_kwargs={"net_arch": [8]})  # fmt: skip


@pytest.mark.parametrize("steps, wraps", [(300, False), (1500, True)])
def test_saved_buffer_holds_the_filled_part_and_loads_at_full_capacity(tmp_path, steps, wraps):
    model = _sac(1000).learn(steps)
    path = tmp_path / "replay_buffer.pkl"
    save_replay_buffer(model, path)
    buf = model.replay_buffer
    assert buf.full is wraps
    filled = buf.buffer_size if wraps else steps
    per_step = sum(getattr(buf, n)[0].nbytes for n in ("observations", "next_observations", "actions", "rewards"))
    assert path.stat().st_size < filled * per_step * 1.5 + 50_000  # not the zeros of an unfilled buffer
    fresh = _sac(1000)
    assert load_replay_buffer(fresh, path) == filled
    loaded = fresh.replay_buffer
    assert loaded.observations.shape == buf.observations.shape and loaded.pos == buf.pos
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(buf, name))
    fresh.learn(200, reset_num_timesteps=False)  # it keeps filling past what was saved
    assert fresh.replay_buffer.size() == min(1000, filled + 200)
