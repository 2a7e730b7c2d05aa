"""A short soak: thousands of random-action steps stay finite with unit quaternions."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.soak import soak  # noqa: E402


def test_short_soak_stays_finite_and_normalised():
    rec = soak(total_env_steps=64 * 1500, num_envs=64, every=64 * 500)
    assert rec["nonfinite_obs"] == 0 and rec["nonfinite_reward"] == 0
    assert rec["max_quat_norm_err"] < 1e-5
    assert rec["episodes"] > 64  # random actions crash and time out: autoreset ran many times
