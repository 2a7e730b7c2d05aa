"""Record an evaluation rollout of a trained run to `RUN/eval.rrd` (called by train.py; open with `rerun`)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from agents.callbacks import EVAL_SEED_OFFSET

if TYPE_CHECKING:
    from agents.config import TrainSettings

EVAL_RECORDING = "eval.rrd"


def record_evaluation(settings: TrainSettings, run_dir: Path, n_worlds: int = 4) -> Path | None:
    """Record the first episode of `n_worlds` worlds of the run's final policy: those of an evaluation.

    The rollout runs in an env built like the held-out evaluations' (`eval_episodes` worlds,
    SameStep autoreset, their seed) and records its first `n_worlds` worlds (all when there are
    fewer), so it shows the evaluation's first episodes, and in the training process it reuses the
    programs the evaluations compiled instead of compiling an env of another shape (BENCHMARKS.md,
    "Tenth session"). The final `model.zip` is used when it exists, else the latest checkpoint. The
    rollout stops once every recorded world has finished its first episode. Without rerun-sdk, or
    with `RERUN=off`, it warns and returns None instead of failing the (finished) training run.

    Returns:
        The path of the recording, or None when nothing was recorded.

    """
    from agents.checkpoint import load_run_policy
    from agents.evaluate import make_eval_env
    from crazyflow_envs.policies import make_policy
    from crazyflow_envs.record import import_rerun, record_rollout

    try:
        import_rerun()
    except ImportError as e:
        warnings.warn(f"no evaluation recording: {e}", stacklevel=2)
        return None
    run_dir = Path(run_dir)
    final = run_dir / "model.zip"
    policy, _ = load_run_policy(str(run_dir), str(final) if final.exists() else None)
    env = make_eval_env(settings.env.id, settings.eval_episodes, settings.env.kwargs).env  # its Gymnasium vector env
    path = run_dir / EVAL_RECORDING
    try:
        record_rollout(
            env, make_policy(policy, env.unwrapped), path, steps=env.unwrapped.cfg.max_episode_steps + 1,
            worlds=range(min(n_worlds, env.num_envs)), seed=settings.seed + EVAL_SEED_OFFSET, until_all_done=True,
            application_id=f"crazyflow_envs_{run_dir.name}",  # rerun ids are entry names: no "/"
        )  # fmt: skip
    except RuntimeError as e:  # rerun disabled by RERUN=off
        warnings.warn(f"no evaluation recording: {e}", stacklevel=2)
        env.close()
        return None
    return path
