"""A first rollout: a batch of ReachPos envs flown by a scripted policy, then by random actions.

    python examples/rollout.py

`gymnasium.make_vec` builds one `DroneVecEnv` whose `num_envs` worlds step together in one jitted
call; observations, rewards and flags come back as NumPy arrays with a leading `num_envs` axis.
"""

from __future__ import annotations

import gymnasium
import numpy as np

import crazyflow_envs  # noqa: F401  (registers the Drone*-v0 ids)
from crazyflow_envs.core import reward_terms_of
from crazyflow_envs.policies import make_policy


def main(num_envs: int = 16, steps: int = 250, seed: int = 0) -> dict[str, float]:
    """Run `steps` env steps with the hover policy and with random actions; return mean returns."""
    env = gymnasium.make_vec("DroneReachPos-v0", num_envs=num_envs)
    print("observation:", env.single_observation_space)
    print("action:", env.single_action_space)  # Box(-1, 1, (4,)): roll, pitch, yaw, thrust around hover

    results = {}
    for name in ("hover", "random"):
        policy = make_policy(name, env.unwrapped, seed=seed)  # dict observation -> (num_envs, 4) actions
        obs, _ = env.reset(seed=seed)
        returns, crashes = np.zeros(num_envs), 0
        for _ in range(steps):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            returns += reward
            crashes += int(np.sum(info["crashed"]))
        # Each unweighted reward term is its own info key, `info["reward_distance"]` and so on (each
        # with a Gymnasium `_key` mask beside it); `reward_terms_of` collects them as {term: value}.
        terms = {k: round(float(np.mean(v)), 3) for k, v in reward_terms_of(info).items()}
        print(f"{name:>6}: mean return {returns.mean():8.2f}, crashes {crashes}, last reward terms {terms}")
        results[name] = float(returns.mean())
    env.close()
    return results


if __name__ == "__main__":
    main()
