"""Training callbacks: periodic evaluation on held-out seeds with early stopping."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from agents.evaluate import evaluate_policy, sb3_policy

#: Evaluation envs are seeded far from the training seed so that no evaluation episode was trained on.
EVAL_SEED_OFFSET = 1_000_003


class EvalSuccessCallback(BaseCallback):
    """Every `eval_every` env steps, evaluate the deterministic policy and stop at `success_threshold`.

    Args:
        env_id: env to evaluate on.
        env_kwargs: its keyword arguments.
        eval_every: env steps between evaluations.
        n_episodes: episodes per evaluation (one batch).
        seed: training seed; the evaluation seed is derived from it and held out.
        success_threshold: stop training once the success rate reaches it.
        history_path: JSON file the evaluation history is written to after each evaluation.
        history: earlier evaluations (a resumed run continues them).

    """

    def __init__(
        self, env_id: str, env_kwargs: dict[str, Any], eval_every: int, n_episodes: int, seed: int,
        success_threshold: float, history_path: Path, history: list[dict[str, Any]] | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.env_id, self.env_kwargs = env_id, env_kwargs
        self.eval_every, self.n_episodes = eval_every, n_episodes
        self.eval_seed = seed + EVAL_SEED_OFFSET
        self.success_threshold = success_threshold
        self.history_path = history_path
        self.history: list[dict[str, Any]] = list(history or [])
        self._t0 = time.perf_counter()
        self._wall_offset = self.history[-1]["wall_s"] if self.history else 0.0
        self._last_eval = self.history[-1]["env_steps"] if self.history else 0
        self.reached = False

    def evaluate(self) -> dict[str, Any]:
        """Run one evaluation now and append it to the history."""
        policy = sb3_policy(self.model, self.model.get_vec_normalize_env())
        result = evaluate_policy(policy, self.env_id, self.n_episodes, self.eval_seed, self.env_kwargs)
        entry = result | {"env_steps": int(self.model.num_timesteps),
                          "wall_s": self._wall_offset + time.perf_counter() - self._t0}  # fmt: skip
        self.history.append(entry)
        self.history_path.write_text(json.dumps(self.history, indent=1))
        self.logger.record("eval/success_rate", entry["success_rate"])
        self.logger.record("eval/mean_return", entry["mean_return"])
        self.reached = entry["success_rate"] >= self.success_threshold
        return entry

    def _on_step(self) -> bool:
        if self.model.num_timesteps - self._last_eval < self.eval_every:
            return True
        self._last_eval = self.model.num_timesteps
        return not self.evaluate()["success_rate"] >= self.success_threshold
