"""Every env id of the suite, registered for `gymnasium.make` and `gymnasium.make_vec` in one place."""

from __future__ import annotations

import functools
from typing import Any

import gymnasium

#: id -> "module:VectorEnvClass"
ENV_IDS = {
    "DroneReachPos-v0": "crazyflow_envs.tasks.reach_pos:ReachPosEnv",
    "DroneReachVel-v0": "crazyflow_envs.tasks.reach_vel:ReachVelEnv",
    "DroneLanding-v0": "crazyflow_envs.tasks.landing:LandingEnv",
    "DroneFigureEightTrajectory-v0": "crazyflow_envs.tasks.figure_eight:FigureEightEnv",
}


def make_single(vector_entry_point: str, **kwargs: Any) -> gymnasium.Env:
    """Entry point of `gymnasium.make`: the batched class of `vector_entry_point` with one world."""
    from crazyflow_envs.single import SingleDroneEnv

    cls = gymnasium.envs.registration.load_env_creator(vector_entry_point)
    return SingleDroneEnv(cls, **kwargs)


def register_all() -> None:
    """Register every id once (importing `crazyflow_envs` calls this)."""
    for env_id, vector_entry_point in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            # make_vec passes the spec's kwargs to the vector class, so the single-env entry point
            # carries its target in a partial rather than in kwargs.
            entry_point=functools.partial(make_single, vector_entry_point),
            vector_entry_point=vector_entry_point,
        )
