"""Training callbacks: held-out evaluation, the best model kept, early stopping, progress, interrupts."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from agents import interrupt
from agents.checkpoint import BEST_MODEL, best_vecnormalize_path, evaluation_score, sb3_policy
from agents.evaluate import make_eval_env, run_episodes
from agents.progress import Progress

#: Evaluation envs are seeded far from the training seed so that no evaluation episode was trained on.
EVAL_SEED_OFFSET = 1_000_003


class EvalSuccessCallback(BaseCallback):
    """Every `eval_every` env steps, evaluate the deterministic policy and stop at `success_threshold`.

    The model (and its observation statistics) of the best evaluation so far is saved as
    `best_model.zip` (`best_vecnormalize.pkl`) next to the history file: late training can make a
    policy worse, and the final `model.zip` is then not the one to keep. The evaluations share one
    env, built at the first; `close()` releases it.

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
        self._env: Any = None

    def run_evaluation(self, policy: Any) -> dict[str, Any]:  # noqa: ANN401
        """Success rate, mean return and task metrics of `policy` on the held-out seed."""
        if self._env is None:
            self._env = make_eval_env(self.env_id, self.n_episodes, self.env_kwargs)
        return run_episodes(policy, self._env, self.eval_seed)

    def close(self) -> None:
        """Close the evaluations' env (a later evaluation builds a new one)."""
        if self._env is not None:
            self._env.close()
            self._env = None

    def evaluate(self) -> dict[str, Any]:
        """Run one evaluation now, append it to the history and keep the model if it is the best."""
        normalizer = self.model.get_vec_normalize_env()
        result = self.run_evaluation(sb3_policy(self.model, normalizer))
        entry = result | {"env_steps": int(self.model.num_timesteps),
                          "wall_s": self._wall_offset + time.perf_counter() - self._t0}  # fmt: skip
        best = max((evaluation_score(e) for e in self.history), default=None)
        self.history.append(entry)
        self.history_path.write_text(json.dumps(self.history, indent=1))
        if best is None or evaluation_score(entry) > best:
            run_dir = self.history_path.parent
            self.model.save(run_dir / BEST_MODEL)
            if normalizer is not None:
                normalizer.save(str(best_vecnormalize_path(run_dir / BEST_MODEL)))
        for key in ("success_rate", "mean_return", "collisions_per_episode"):
            if key in entry:
                self.logger.record(f"eval/{key}", entry[key])
        self.reached = entry["success_rate"] >= self.success_threshold
        return entry

    def _on_step(self) -> bool:
        if self.model.num_timesteps - self._last_eval < self.eval_every:
            return True
        self._last_eval = self.model.num_timesteps
        return not self.evaluate()["success_rate"] >= self.success_threshold


class ProgressCallback(BaseCallback):
    """SB3 callback drawing `Progress` (instead of SB3's rich bar, which the JAX agents do not have)."""

    def __init__(self, total: int, desc: str) -> None:
        super().__init__()
        self.total, self.desc = total, desc
        self.progress: Progress | None = None

    def _on_training_start(self) -> None:
        self.progress = Progress(self.total, int(self.model.num_timesteps), self.desc)

    def _on_step(self) -> bool:
        self.progress.update_to(int(self.model.num_timesteps))
        return True

    def close(self, steps: int, finished: bool = True) -> None:
        """Close the bar (training may also end by an interrupt, after which SB3 calls no callback)."""
        if self.progress is not None:
            self.progress.close(steps, finished)
            self.progress = None


class InterruptCallback(BaseCallback):
    """Stop `learn` at the next env step once SIGINT/SIGTERM came (`agents.interrupt`); the caller saves."""

    def _on_step(self) -> bool:
        interrupt.progress(unsaved=True)  # from now on an interrupt must write a checkpoint first
        return interrupt.requested() is None
