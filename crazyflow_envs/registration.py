"""Every env id of the suite, registered for `gymnasium.make` and `gymnasium.make_vec` in one place."""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from typing import Any

import gymnasium

#: id -> "module:VectorEnvClass"
ENV_IDS = {
    "DroneReachPos-v0": "crazyflow_envs.tasks.reach_pos:ReachPosEnv",
    "DroneReachVel-v0": "crazyflow_envs.tasks.reach_vel:ReachVelEnv",
    "DroneLanding-v0": "crazyflow_envs.tasks.landing:LandingEnv",
    "DroneFigureEightTrajectory-v0": "crazyflow_envs.tasks.figure_eight:FigureEightEnv",
}


def make_single(vector_entry_point: str | Callable[..., Any], **kwargs: Any) -> gymnasium.Env:
    """Entry point of `gymnasium.make`: the batched class of `vector_entry_point` with one world."""
    from crazyflow_envs.single import SingleDroneEnv

    cls = vector_entry_point
    if isinstance(cls, str):
        cls = gymnasium.envs.registration.load_env_creator(cls)
    return SingleDroneEnv(cls, **kwargs)


def register(env_id: str, vector_entry_point: str | Callable[..., Any]) -> None:
    """Register `env_id` for `gymnasium.make` (one world) and `gymnasium.make_vec` (batched).

    `vector_entry_point` is a `DroneVecEnv` subclass or its "module:Class" string. A task outside
    this package registers itself in one line of its own module, e.g.
    `register("DroneGate-v0", GateEnv)` in `examples/tasks/gate.py`; the id
    "examples.tasks.gate:DroneGate-v0" (Gymnasium's "module:id" form) then imports that module
    first, wherever an id is accepted (`gymnasium.make_vec`, `env.id` of train.py, the recorder).
    Registering an id again replaces its entry (a module imported twice, as a script and by name).
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env_id must be a non-empty string such as 'DroneGate-v0', got {env_id!r}")
    if not (isinstance(vector_entry_point, str) or callable(vector_entry_point)):
        raise ValueError(f"vector_entry_point must be a class or a 'module:Class' string, got {vector_entry_point!r}")
    gymnasium.registry.pop(env_id, None)
    gymnasium.register(
        id=env_id,
        # make_vec passes the spec's kwargs to the vector class, so the single-env entry point
        # carries its target in a partial rather than in kwargs.
        entry_point=functools.partial(make_single, vector_entry_point),
        vector_entry_point=vector_entry_point,
    )


def resolve_id(env_id: str) -> str:
    """The registered id of `env_id`, importing its module first for Gymnasium's "module:EnvId" form.

    Raises ValueError when the id is not registered (after the import).
    """
    if not isinstance(env_id, str):
        raise ValueError(f"env id must be a string, got {env_id!r}")
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as e:
            raise ValueError(f"env id {env_id!r}: cannot import module {module!r} ({e})") from None
    if name not in gymnasium.registry:
        raise ValueError(
            f"unknown env id {env_id!r} (not registered); expected one of {list(ENV_IDS)} "
            "or 'module:EnvId' of a module that registers it"
        )
    return name


def register_all() -> None:
    """Register every id of `ENV_IDS` once (importing `crazyflow_envs` calls this)."""
    for env_id, vector_entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            register(env_id, vector_entry_point)
