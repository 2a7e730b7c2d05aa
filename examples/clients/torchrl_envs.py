"""The envs in torchrl: `GymEnv` by id, `GymWrapper` around the batched env, the swarm through `PettingZooWrapper`.

    python examples/clients/torchrl_envs.py

torchrl builds the env from its registered id and reads the spaces into TensorSpecs;
`check_env_specs` runs a short rollout and compares every tensor with its spec. For many envs, wrap
`gymnasium.make_vec` (one batched env in this process) rather than `GymEnv(id, num_envs=n)`, which
starts n worker processes of Gymnasium's `AsyncVectorEnv` (see docs/rl-libraries.md).
"""

from __future__ import annotations

import gymnasium
from tensordict import TensorDict
from torchrl.envs import GymEnv, GymWrapper, PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import crazyflow_envs  # noqa: F401 - registers the ids
from crazyflow_envs.swarm import parallel_env


def main(steps: int = 100) -> dict[str, TensorDict]:
    """Check each env's specs and return a `steps`-step random rollout of each."""
    rollouts = {}
    for name, env in {
        "single": GymEnv("DroneReachPos-v0"),
        "vector": GymWrapper(gymnasium.make_vec("DroneReachPos-v0", num_envs=4, autoreset_mode="Disabled")),
        "swarm": PettingZooWrapper(parallel_env(n_drones=4, max_cycles=400), use_mask=True),
    }.items():
        check_env_specs(env, seed=0)
        rollouts[name] = env.rollout(steps, break_when_any_done=False)
        env.close()
    return rollouts


if __name__ == "__main__":
    for name, rollout in main().items():
        print(name, rollout.batch_size, sorted(rollout["next"].keys()))
