"""Train with Stable-Baselines3 into a run folder: env, model, callbacks, checkpoints, summary."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents import interrupt
from agents.callbacks import EvalSuccessCallback, InterruptCallback, ProgressCallback
from agents.checkpoint import CHECKPOINT_PREFIX, replay_buffer_path, vecnormalize_path
from agents.config import TrainSettings
from agents.factory import ALGORITHMS, check_algorithm_kwargs, load_algorithm, make_algorithm
from agents.plots import plot_learning_curve
from agents.replay import load_replay_buffer, save_replay_buffer
from agents.runs import resume_point
from agents.swarm_vec_env import SWARM_ENV_NAME, SwarmEvalCallback, make_swarm_sb3_vec_env
from agents.vec_env import make_sb3_vec_env


def _make_env(settings: TrainSettings, resume_stats: Path | None) -> VecNormalize | VecMonitor:
    env_cfg = settings.env
    if env_cfg.name == SWARM_ENV_NAME:  # PettingZoo swarm: num_envs worlds, one SB3 entry per (world, drone)
        base = make_swarm_sb3_vec_env(env_cfg.num_envs, seed=settings.seed, **env_cfg.kwargs)
    else:
        base = make_sb3_vec_env(env_cfg.id, env_cfg.num_envs, seed=settings.seed, **env_cfg.kwargs)
    venv = VecMonitor(base)
    if not (env_cfg.norm_obs or env_cfg.norm_reward):
        return venv
    if resume_stats is not None and resume_stats.exists():
        try:
            venv = VecNormalize.load(str(resume_stats), venv)
        except Exception as e:  # a truncated pickle raises any of several errors
            raise ValueError(f"normaliser statistics {str(resume_stats)!r} could not be loaded ({e})") from None
        venv.training = True
        return venv
    gamma = settings.agent.kwargs.get("gamma", 0.99)
    return VecNormalize(venv, norm_obs=env_cfg.norm_obs, norm_reward=env_cfg.norm_reward, gamma=gamma)


class _Checkpoints(CheckpointCallback):
    """SB3's checkpoints; of the replay buffers (off-policy agents) only the newest is kept."""

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save_now()
        return True

    def save_now(self) -> None:
        """Write a checkpoint of the model at its current step count (periodically, and on an interrupt)."""
        Path(self.save_path).mkdir(parents=True, exist_ok=True)
        self.num_timesteps = self.model.num_timesteps  # the checkpoint's name (an interrupt may come between steps)
        self.model.save(self._checkpoint_path(extension="zip"))
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            newest = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
            save_replay_buffer(self.model, newest)
            for old in Path(self.save_path).glob(f"{CHECKPOINT_PREFIX}_replay_buffer_*_steps.pkl"):
                if old != newest:
                    old.unlink()
        if self.save_vecnormalize and self.model.get_vec_normalize_env() is not None:
            self.model.get_vec_normalize_env().save(self._checkpoint_path("vecnormalize_", extension="pkl"))


def _restore_replay_buffer(model: Any, checkpoint: Path) -> int:  # noqa: ANN401
    """Load the replay buffer saved with `checkpoint` into an off-policy `model`; its size (0 if none)."""
    path = replay_buffer_path(checkpoint)
    if not path.exists():
        print(f"warning: no replay buffer {path.name} next to {checkpoint}; the buffer starts empty", flush=True)
        return 0
    try:
        return load_replay_buffer(model, path)
    except Exception as e:  # a truncated pickle raises any of several errors
        raise ValueError(f"replay buffer {str(path)!r} could not be loaded ({type(e).__name__}: {e})") from None


def _previous_history(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / "evaluations.json"
    return json.loads(path.read_text()) if path.exists() else []


def train_sb3(settings: TrainSettings, run_dir: Path) -> dict[str, Any]:
    """Train, evaluating and checkpointing on the way; returns the run summary (also summary.json)."""
    check_algorithm_kwargs(settings.agent)
    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    t0 = time.perf_counter()
    resume_ckpt, resume_dir = resume_point(settings.resume) if settings.resume else (None, None)
    history = _previous_history(resume_dir) if resume_dir is not None else []
    interrupt.check(0)
    env = _make_env(settings, vecnormalize_path(resume_ckpt) if resume_ckpt else None)
    interrupt.check(0)  # building the env compiled its step: a Ctrl-C then stops here
    off_policy = issubclass(ALGORITHMS[settings.agent.name], OffPolicyAlgorithm)
    restored = None
    if resume_ckpt is not None:
        model = load_algorithm(settings.agent.name, str(resume_ckpt), env=env)
        model.tensorboard_log = str(run_dir / "tb")
        restored = _restore_replay_buffer(model, resume_ckpt) if off_policy else None
    else:
        model = make_algorithm(settings.agent, env, settings.seed, tensorboard_log=str(run_dir / "tb"))
    history = [h for h in history if h["env_steps"] <= model.num_timesteps]
    interrupt.progress(unsaved=False, steps=model.num_timesteps)
    interrupt.check(model.num_timesteps)

    evaluator_cls = SwarmEvalCallback if settings.env.name == SWARM_ENV_NAME else EvalSuccessCallback
    evaluator = evaluator_cls(
        settings.env.id, settings.env.kwargs, settings.eval_every, settings.eval_episodes, settings.seed,
        settings.success_threshold, run_dir / "evaluations.json", history,
    )  # fmt: skip
    checkpoints = _Checkpoints(
        save_freq=max(1, settings.checkpoint_every // env.num_envs),  # env steps per call of the VecEnv
        save_path=str(run_dir / "checkpoints"),
        name_prefix=CHECKPOINT_PREFIX,
        save_vecnormalize=True,
        save_replay_buffer=off_policy,
    )
    remaining = settings.agent.total_timesteps - model.num_timesteps
    progress = ProgressCallback(settings.agent.total_timesteps, settings.agent.name)
    if remaining > 0:
        try:
            model.learn(
                total_timesteps=remaining,
                callback=CallbackList([progress, InterruptCallback(), evaluator, checkpoints]),
                reset_num_timesteps=resume_ckpt is None,
                tb_log_name="run",
            )
        finally:
            progress.close(model.num_timesteps, finished=interrupt.requested() is None)
        if interrupt.requested() is not None:
            checkpoints.save_now()  # what the next `resume=` continues from
            model.logger.close()
            env.close()
            evaluator.close()
            interrupt.check(model.num_timesteps)
    if not evaluator.history or evaluator.history[-1]["env_steps"] != model.num_timesteps:
        evaluator.evaluate()
    model.save(run_dir / "model.zip")
    if off_policy:
        save_replay_buffer(model, replay_buffer_path(run_dir / "model.zip"))
    if isinstance(env, VecNormalize):
        env.save(str(run_dir / "vecnormalize.pkl"))
    env.close()
    evaluator.close()

    final = evaluator.history[-1]
    summary = {
        "success_rate": final["success_rate"],
        "mean_return": final["mean_return"],
        "env_steps": int(model.num_timesteps),
        "wall_s": (history[-1]["wall_s"] if history else 0.0) + time.perf_counter() - t0,
        "seed": settings.seed,
        "env": settings.env.id,
        "agent": settings.agent.name,
        "reached_threshold": final["success_rate"] >= settings.success_threshold,
        "resumed_from": str(resume_ckpt) if resume_ckpt else None,
        "replay_buffer_restored": restored,  # transitions loaded on resume (off-policy agents)
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    plot_learning_curve(evaluator.history, run_dir / "learning_curve.png", f"{settings.env.id} / {settings.agent.name}")
    return summary
