"""The envs in torchrl: `GymEnv` by id, `GymWrapper` around the batched env, the swarm through `PettingZooWrapper`.

    python examples/clients/torchrl_envs.py

torchrl builds the env from its registered id and reads the spaces into TensorSpecs;
`check_env_specs` runs a short rollout and compares every tensor with its spec. For many envs, wrap
`gymnasium.make_vec` (one batched env in this process) rather than `GymEnv(id, num_envs=n)`, whose
worker processes run Gymnasium's `NextStep` autoreset (see docs/rl-libraries.md). With
`autoreset_mode="Disabled"` torchrl resets ended envs itself and reads no info keys unless told
to: its `default_info_dict_reader` with batched specs adds `is_success` and `crashed` to the data.
With `autoreset_mode="SameStep"` the env resets ended envs in the same step and torchrl reads
every info key (flags and the `reward_<term>` terms) and each ended env's `final_obs` itself; it
finds `final_obs` only for a Box observation (torchrl 0.15), hence `obs_mode="box"`.
"""

from __future__ import annotations

import gymnasium
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.envs import GymEnv, GymWrapper, PettingZooWrapper, default_info_dict_reader
from torchrl.envs.utils import check_env_specs

import crazyflow_envs  # noqa: F401 - registers the ids
from crazyflow_envs.swarm import parallel_env


def main(steps: int = 100, num_envs: int = 4, max_episode_time: float = 5.0) -> dict[str, TensorDict]:
    """Check each env's specs and return a `steps`-step random rollout of each (episode length of the batched envs)."""
    kwargs = {"num_envs": num_envs, "max_episode_time": max_episode_time}
    vector = GymWrapper(gymnasium.make_vec("DroneReachPos-v0", autoreset_mode="Disabled", **kwargs))
    flag = Categorical(2, (num_envs,), dtype=torch.bool)  # one boolean per env
    vector.set_info_dict_reader(default_info_dict_reader(["is_success", "crashed"], spec=[flag, flag]))
    rollouts = {}
    for name, env in {
        "single": GymEnv("DroneReachPos-v0"),
        "vector": vector,
        "same_step": GymWrapper(
            gymnasium.make_vec("DroneReachPos-v0", autoreset_mode="SameStep", obs_mode="box", **kwargs)
        ),
        "swarm": PettingZooWrapper(parallel_env(n_drones=4, max_cycles=400), use_mask=True),
    }.items():
        check_env_specs(env, seed=0)
        rollouts[name] = env.rollout(steps, break_when_any_done=False)
        env.close()
    return rollouts


if __name__ == "__main__":
    for name, rollout in main().items():
        print(name, rollout.batch_size, sorted(rollout["next"].keys()))
