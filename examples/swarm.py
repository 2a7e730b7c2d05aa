"""A swarm rollout with PettingZoo: eight drones fly to their formation slots.

    python examples/swarm.py

`SwarmEnv` is a PettingZoo `ParallelEnv`: observations, actions, rewards and flags are dicts keyed
by agent name. Here a proportional law on the slot error plays the policy: it tilts each drone
towards its slot. `BatchedSwarmEnv` runs many such worlds at once with arrays instead of dicts.
"""

from __future__ import annotations

import numpy as np

from crazyflow_envs.swarm import SwarmEnv


def slot_policy(obs: np.ndarray) -> np.ndarray:
    """Action (4,) from one agent's observation: tilt towards the slot, thrust on the height error."""
    slot_error, vel = obs[0:3], obs[3:6]  # slot - pos [m], velocity [m/s]
    ax, ay, az = 1.0 * slot_error - 0.8 * vel
    # Roll tilts towards -y, pitch towards +x (action units: fractions of the maximum tilt).
    return np.clip(np.array([-ay, ax, 0.0, 2.0 * az], np.float32), -1.0, 1.0)


def main(n_drones: int = 8, seed: int = 0, formation: str = "circle") -> dict[str, float]:
    """Run one episode; return the summed reward per policy ("slot" and "zero")."""
    results = {}
    for name in ("slot", "zero"):
        env = SwarmEnv(n_drones=n_drones, formation=formation)
        observations, infos = env.reset(seed=seed)
        total, steps = 0.0, 0
        while env.agents:
            actions = {
                agent: slot_policy(observations[agent]) if name == "slot" else np.zeros(4, np.float32)
                for agent in env.agents
            }
            observations, rewards, terminations, truncations, infos = env.step(actions)
            total += sum(rewards.values())
            steps += 1
        success = any(info.get("is_success", False) for info in infos.values())
        print(f"{name:>4} policy: {steps} steps, summed reward {total:8.1f}, formation held: {success}")
        results[name] = total
        env.close()
    return results


if __name__ == "__main__":
    main()
