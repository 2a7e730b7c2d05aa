"""The counting of an evaluation: the first episode of each env, fed one batched env step at a time."""

from __future__ import annotations

import numpy as np


class FirstEpisodes:
    """Return, length and success of the first episode of each of `n` envs.

    Both evaluations count with it: the host one (`agents.evaluate.run_episodes`, one env step at a
    time) and the device one (`agents.device_eval`, a rollout's steps at a time). Steps after an
    env's first episode ended do not count.
    """

    def __init__(self, n: int) -> None:
        self.finished, self.success = np.zeros(n, bool), np.zeros(n, bool)
        self.returns, self.lengths = np.zeros(n), np.zeros(n, np.int64)

    def add(self, reward: np.ndarray, ended: np.ndarray, success: np.ndarray) -> None:
        """One env step of every env: its reward, whether its episode ended, whether that end is a success."""
        self.returns += np.where(self.finished, 0.0, reward)
        self.lengths += ~self.finished
        self.success |= success & ended & ~self.finished
        self.finished |= ended

    @property
    def done(self) -> bool:
        """Every env's first episode has ended."""
        return bool(self.finished.all())

    def result(self) -> dict[str, float]:
        """{success_rate, mean_return, mean_length, episodes}."""
        return {"success_rate": float(self.success.mean()), "mean_return": float(self.returns.mean()),
                "mean_length": float(self.lengths.mean()), "episodes": int(self.finished.size)}  # fmt: skip
