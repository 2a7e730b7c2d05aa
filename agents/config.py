"""Typed training configuration: Hydra composes YAML into these dataclasses and validates it.

Unknown keys and wrong types fail in Hydra's composition (the schema is structured); bad values
fail in `__post_init__` when `OmegaConf.to_object` builds the objects, before any env or model
is built, so nothing is compiled for a configuration that cannot run.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

SB3_AGENTS = ("ppo", "sac", "td3")
JAX_AGENTS = ("ppo_jax", "apg")
LR_SCHEDULES = ("constant", "linear")
ACTIVATIONS = ("tanh", "relu", "elu", "silu")
#: Summary values a sweep can optimise (`objective`).
OBJECTIVES = ("success_rate", "mean_return")


@dataclasses.dataclass
class EnvSettings:
    """Which env to train on and how many copies run in the batch.

    Attributes:
        name: short name of the config option (reach_pos, landing, ...).
        id: registered Gymnasium id, e.g. "DroneReachPos-v0".
        num_envs: parallel envs in the training batch.
        kwargs: keyword arguments of the env (e.g. dynamics, max_episode_time, ranges).
        norm_obs: normalise observations with running statistics (SB3 VecNormalize).
        norm_reward: normalise rewards by a running return scale.

    """

    name: str = "reach_pos"
    id: str = "DroneReachPos-v0"
    num_envs: int = 256
    kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    norm_obs: bool = True
    norm_reward: bool = True

    def __post_init__(self) -> None:
        if self.num_envs < 1:
            raise ValueError(f"env.num_envs must be >= 1, got {self.num_envs}")


@dataclasses.dataclass
class AgentSettings:
    """Algorithm, network and budget.

    Attributes:
        name: ppo, sac, td3 (Stable-Baselines3) or ppo_jax, apg (JAX-native).
        total_timesteps: training budget in env steps.
        learning_rate: optimiser step size.
        learning_rate_schedule: "constant", or "linear" from `learning_rate` down to zero at
            `total_timesteps` (Stable-Baselines3 agents only).
        net_arch: hidden layer sizes of the policy (and value) networks.
        activation: hidden activation: tanh, relu, elu or silu.
        log_std_init: initial log standard deviation of the Gaussian policy.
        kwargs: further keyword arguments of the algorithm's constructor.

    """

    name: str = "ppo"
    total_timesteps: int = 3_000_000
    learning_rate: float = 1e-3
    learning_rate_schedule: str = "constant"
    net_arch: list[int] = dataclasses.field(default_factory=lambda: [64, 64])
    activation: str = "tanh"
    log_std_init: float = -1.0
    kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name not in SB3_AGENTS + JAX_AGENTS:
            raise ValueError(f"agent.name={self.name!r} is unknown; expected one of {SB3_AGENTS + JAX_AGENTS}")
        if self.total_timesteps < 1:
            raise ValueError(f"agent.total_timesteps must be >= 1, got {self.total_timesteps}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"agent.learning_rate must be a positive number, got {self.learning_rate}")
        if self.learning_rate_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"agent.learning_rate_schedule={self.learning_rate_schedule!r} is unknown; "
                f"expected one of {LR_SCHEDULES}"
            )
        if self.learning_rate_schedule != "constant" and self.name in JAX_AGENTS:
            raise ValueError(
                f"agent.learning_rate_schedule={self.learning_rate_schedule!r}: {self.name} supports only 'constant'"
            )
        if not self.net_arch or any(n < 1 for n in self.net_arch):
            raise ValueError(f"agent.net_arch must be a non-empty list of positive sizes, got {self.net_arch}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"agent.activation={self.activation!r} is unknown; expected one of {ACTIVATIONS}")


@dataclasses.dataclass
class TrainSettings:
    """A training run.

    Attributes:
        env: env settings (config group `env`).
        agent: agent settings (config group `agent`).
        seed: seed of the training envs and the networks; evaluation uses held-out seeds.
        eval_every: env steps between evaluations.
        eval_episodes: episodes per evaluation (run as one batch).
        success_threshold: stop early once the evaluation success rate reaches it.
        checkpoint_every: env steps between checkpoints.
        resume: run folder or checkpoint file to continue from; its step count carries on.
        record: record evaluation rollouts with rerun into the run folder.
        objective: summary value `train.py` returns to Hydra's sweepers (optuna maximises it).
        torch_threads: threads for PyTorch (0 = PyTorch's default). One by default: the networks
            are small, and PyTorch's worker threads spinning against JAX's thread pool made SB3's
            PPO updates 35x slower on 2 cores (540 vs 18,900 env steps/s measured).

    """

    env: EnvSettings = dataclasses.field(default_factory=EnvSettings)
    agent: AgentSettings = dataclasses.field(default_factory=AgentSettings)
    seed: int = 0
    eval_every: int = 100_000
    eval_episodes: int = 256
    success_threshold: float = 0.95
    checkpoint_every: int = 200_000
    resume: str | None = None
    record: bool = True
    torch_threads: int = 1
    objective: str = "success_rate"

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective={self.objective!r} is unknown; expected one of {OBJECTIVES}")
        for name in ("eval_every", "eval_episodes", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.success_threshold <= 1.0:
            raise ValueError(f"success_threshold must be in (0, 1], got {self.success_threshold}")
        if self.torch_threads < 0:
            raise ValueError(f"torch_threads must be >= 0, got {self.torch_threads}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")


def register_configs() -> None:
    """Register the schemas with Hydra's ConfigStore.

    train.yaml lists `train_schema` first; the env and agent configs extend `/env_schema` and
    `/agent_schema`.
    """
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainSettings)
    # Outside the env and agent groups, so that `env=env_schema` is neither listed nor selectable.
    cs.store(name="env_schema", node=EnvSettings)
    cs.store(name="agent_schema", node=AgentSettings)
