"""Run-folder layout: where models, normaliser statistics and checkpoints live, and how to load them.

RUN/config.yaml                   resolved configuration
RUN/model.zip, vecnormalize.pkl   final model and observation statistics
RUN/best_model.zip, best_vecnormalize.pkl   the model of the best evaluation (the JAX agents keep
    their observation statistics inside each model file)
RUN/replay_buffer.pkl, checkpoints/model_replay_buffer_<N>_steps.pkl   SAC/TD3 replay buffers
    (the final one, and the newest checkpoint's only: each holds up to buffer_size transitions)
RUN/checkpoints/model_<N>_steps.zip, model_vecnormalize_<N>_steps.pkl
RUN/evaluations.json, summary.json, learning_curve.png, tb/, eval.rrd
"""

from __future__ import annotations

import pickle
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

#: A deterministic policy: a batch of flat observations (n, obs_dim) to actions (n, 4).
Policy = Callable[[np.ndarray], np.ndarray]
CHECKPOINT_PREFIX = "model"
BEST_MODEL = "best_model.zip"
_STEPS = re.compile(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest model of a run: `model.zip` of a finished run, else the checkpoint with the most steps.

    A run writes `model.zip` only when it ends, after its last periodic checkpoint, so the final
    model wins; a run that was killed has only checkpoints.
    """
    final = run_dir / "model.zip"
    if final.exists():
        return final
    ckpts = sorted(
        ((int(m.group(1)), p) for p in (run_dir / "checkpoints").glob("*.zip") if (m := _STEPS.search(p.name))),
        key=lambda t: t[0],
    )
    return ckpts[-1][1] if ckpts else None


def evaluation_score(entry: dict[str, Any]) -> tuple[float, float]:
    """Evaluations are ranked by success rate, ties by mean return (the best one is `BEST_MODEL`)."""
    return entry["success_rate"], entry["mean_return"]


def best_vecnormalize_path(model_path: Path) -> Path:
    """Normaliser statistics of the best evaluated model, next to it."""
    return model_path.with_name("best_vecnormalize.pkl")


def vecnormalize_path(model_path: Path) -> Path:
    """Normaliser statistics saved next to a model or checkpoint."""
    if model_path.name == BEST_MODEL:
        return best_vecnormalize_path(model_path)
    m = _STEPS.search(model_path.name)
    if m:
        return model_path.with_name(f"{CHECKPOINT_PREFIX}_vecnormalize_{m.group(1)}_steps.pkl")
    return model_path.with_name("vecnormalize.pkl")


def replay_buffer_path(model_path: Path) -> Path:
    """Replay buffer saved with a model or checkpoint (off-policy agents)."""
    m = _STEPS.search(model_path.name)
    if m:
        return model_path.with_name(f"{CHECKPOINT_PREFIX}_replay_buffer_{m.group(1)}_steps.pkl")
    return model_path.with_name("replay_buffer.pkl")


def resolve_checkpoint(path: str) -> tuple[Path, Path]:
    """(model file, run folder) for a run folder or a checkpoint file; clear errors when missing."""
    p = Path(path).expanduser()
    if p.is_dir():
        ckpt = latest_checkpoint(p)
        if ckpt is None:
            raise ValueError(f"run folder {path!r} has no checkpoint (checkpoints/*.zip) or model.zip")
        run_dir = p
    elif p.is_file():
        ckpt = p
        run_dir = p.parent.parent if p.parent.name == "checkpoints" else p.parent
    else:
        raise ValueError(f"checkpoint {path!r} does not exist")
    return ckpt, run_dir


def load_settings(run_dir: Path) -> dict[str, Any]:
    """The resolved configuration saved in a run folder."""
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.exists():
        raise ValueError(f"run folder {str(run_dir)!r} has no config.yaml")
    try:
        settings = yaml.safe_load(cfg_path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{cfg_path} is not valid YAML: {' '.join(str(e).split())}") from None
    for section, key in (("env", "id"), ("agent", "name")):
        if (
            not isinstance(settings, dict)
            or not isinstance(settings.get(section), dict)
            or key not in settings[section]
        ):
            raise ValueError(f"{cfg_path} is not a run configuration: it has no {section}.{key}")
    return settings


def load_normalizer(path: Path) -> Any | None:  # noqa: ANN401
    """The VecNormalize saved with a model (its statistics, without an env), or None if the run did not normalise."""
    if not path.exists():
        return None
    try:
        with path.open("rb") as f:
            return pickle.load(f)
    except Exception as e:  # a truncated pickle raises any of several errors
        raise ValueError(f"normaliser statistics {str(path)!r} could not be loaded ({type(e).__name__}: {e})") from None


def sb3_policy(model: Any, normalizer: Any | None = None) -> Policy:  # noqa: ANN401
    """Deterministic policy of an SB3 model; `normalizer` is the run's (possibly unpickled) VecNormalize."""

    def policy(obs: np.ndarray) -> np.ndarray:
        if normalizer is not None:
            obs = normalizer.normalize_obs(obs)
        action, _ = model.predict(obs, deterministic=True)
        return action

    return policy


def load_policy_for_env(path: str, env_id: str) -> tuple[Policy, dict[str, Any]]:
    """The `crazyflow_envs.policy_loaders` entry point `run`: a run's policy and env kwargs, checked against `env_id`.

    `path` is a run folder or a model file in one (`crazyflow_envs.policies.load_policy_file`).
    """
    p = Path(path).expanduser()
    policy, settings = load_run_policy(str(p) if p.is_dir() else None, None if p.is_dir() else str(p))
    trained_on = settings["env"]["id"]
    if trained_on != env_id:
        raise ValueError(f"policy {path!r} was trained on {trained_on}, not {env_id}")
    return policy, dict(settings["env"].get("kwargs") or {})


def load_run_policy(run_dir: str | None, checkpoint: str | None = None) -> tuple[Any, dict[str, Any]]:  # noqa: ANN401
    """A deterministic policy and the run's settings, from a run folder or a checkpoint file."""
    from agents.factory import load_algorithm

    ckpt, folder = resolve_checkpoint(checkpoint or run_dir)  # type: ignore[arg-type]
    if run_dir is not None:
        folder = Path(run_dir)
    settings = load_settings(folder)
    name = settings["agent"]["name"]
    if name in ("ppo_jax", "apg"):
        from agents.jax_policy import load_jax_policy

        return load_jax_policy(ckpt), settings
    model = load_algorithm(name, str(ckpt))
    return sb3_policy(model, load_normalizer(vecnormalize_path(ckpt))), settings
