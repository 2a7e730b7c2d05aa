"""Multi-drone formation flight: the PettingZoo `SwarmEnv`, its batched form and the pure core."""

from crazyflow_envs.swarm.batched import BatchedSwarmEnv
from crazyflow_envs.swarm.core import DEFAULT_WEIGHTS, SwarmConfig, SwarmState
from crazyflow_envs.swarm.formation import Formation
from crazyflow_envs.swarm.parallel import SwarmEnv, parallel_env

__all__ = ["DEFAULT_WEIGHTS", "BatchedSwarmEnv", "Formation", "SwarmConfig", "SwarmEnv", "SwarmState", "parallel_env"]
