"""Build Stable-Baselines3 algorithms and their policies from the typed settings."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv

from agents.config import AgentSettings

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "elu": torch.nn.ELU,
    "silu": torch.nn.SiLU,
}


def check_algorithm_kwargs(agent: AgentSettings) -> None:
    """Fail early, before any env is built, on constructor keywords the algorithm does not take."""
    cls = ALGORITHMS[agent.name]
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env"}
    unknown = sorted(set(agent.kwargs) - accepted)
    if unknown:
        raise ValueError(f"agent.kwargs: {cls.__name__} does not take {unknown}; it takes {sorted(accepted)}")
    reserved = sorted({"learning_rate", "policy_kwargs", "seed"} & set(agent.kwargs))
    if reserved:
        raise ValueError(f"agent.kwargs: set {reserved} through the agent's own fields, not kwargs")


def policy_kwargs(agent: AgentSettings) -> dict[str, Any]:
    """Network sizes and activation; on-policy PPO also gets the initial log std."""
    kwargs: dict[str, Any] = {"net_arch": list(agent.net_arch), "activation_fn": ACTIVATIONS[agent.activation]}
    if agent.name in ("ppo", "sac"):
        kwargs["log_std_init"] = agent.log_std_init
    return kwargs


def learning_rate(agent: AgentSettings) -> float | LinearSchedule:
    """SB3's learning rate: a constant, or a function of the remaining progress (1 at the start, 0 at the end)."""
    if agent.learning_rate_schedule == "linear":
        return LinearSchedule(agent.learning_rate, 0.0, 1.0)
    return agent.learning_rate


def make_algorithm(agent: AgentSettings, env: VecEnv, seed: int, tensorboard_log: str | None = None) -> BaseAlgorithm:
    """A fresh SB3 algorithm of `agent.name` on `env`."""
    check_algorithm_kwargs(agent)
    kwargs = dict(agent.kwargs)
    if agent.name == "td3" and "action_noise" not in kwargs:
        n = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), 0.1 * np.ones(n))
    return ALGORITHMS[agent.name](
        "MlpPolicy",
        env,
        learning_rate=learning_rate(agent),
        policy_kwargs=policy_kwargs(agent),
        seed=seed,
        tensorboard_log=tensorboard_log,
        verbose=0,
        **kwargs,
    )


def load_algorithm(name: str, path: str, env: VecEnv | None = None) -> BaseAlgorithm:
    """Load a saved SB3 model of algorithm `name`; a missing or damaged file gives one clear error."""
    try:
        return ALGORITHMS[name].load(path, env=env, device="cpu")
    except FileNotFoundError:
        raise ValueError(f"checkpoint {path!r} does not exist") from None
    except Exception as e:  # zip, pickle and torch errors all mean the same thing to a user
        raise ValueError(f"checkpoint {path!r} could not be loaded ({type(e).__name__}: {e})") from None
