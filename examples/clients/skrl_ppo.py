"""skrl's PPO on the batched env, with skrl's torch or JAX backend from one configuration.

    python examples/clients/skrl_ppo.py            # torch
    python examples/clients/skrl_ppo.py jax

`gymnasium.make_vec` gives one batched env; skrl's `wrap_env` takes it as a Gymnasium vector env.
`obs_mode="box"` gives the flat observation skrl's model instantiators expect. skrl's `Runner`
builds models, memory, agent and trainer from the dict below (skrl's YAML format).
"""

from __future__ import annotations

import sys

import gymnasium

import crazyflow_envs  # noqa: F401 - registers the ids

MLP = [{"name": "net", "input": "OBSERVATIONS", "layers": [64, 64], "activations": "tanh"}]
CFG = {
    "seed": 0,
    "models": {
        "separate": True,
        "policy": {"class": "GaussianMixin", "clip_actions": False, "clip_log_std": True, "min_log_std": -20.0,
                   "max_log_std": 2.0, "initial_log_std": -1.0, "network": MLP, "output": "ACTIONS"},
        "value": {"class": "DeterministicMixin", "clip_actions": False, "network": MLP, "output": "ONE"},
    },
    "memory": {"class": "RandomMemory", "memory_size": -1},  # -1: one rollout
    "agent": {"class": "PPO", "rollouts": 16, "learning_epochs": 4, "mini_batches": 4, "learning_rate": 1e-3,
              "discount_factor": 0.99, "gae_lambda": 0.95,
              "observation_preprocessor": "RunningStandardScaler", "value_preprocessor": "RunningStandardScaler",
              "experiment": {"directory": "runs/skrl", "write_interval": "auto", "checkpoint_interval": "auto"}},
    "trainer": {"class": "SequentialTrainer", "timesteps": 20_000, "headless": True},
}  # fmt: skip


def main(backend: str = "torch", timesteps: int = 20_000, num_envs: int = 64, directory: str = "runs/skrl"):
    """Train for `timesteps` steps of the vector env (num_envs env-steps each); return skrl's agent."""
    if backend == "jax":
        from skrl.envs.wrappers.jax import wrap_env
        from skrl.utils.runner.jax import Runner
    else:
        from skrl.envs.wrappers.torch import wrap_env
        from skrl.utils.runner.torch import Runner
    env = wrap_env(gymnasium.make_vec("DroneReachPos-v0", num_envs=num_envs, obs_mode="box"), wrapper="gymnasium")
    cfg = {**CFG, "trainer": {**CFG["trainer"], "timesteps": timesteps}}
    cfg["agent"] = {**cfg["agent"], "experiment": {**cfg["agent"]["experiment"], "directory": directory}}
    runner = Runner(env, cfg)
    runner.run("train")
    env.close()
    return runner.agent


if __name__ == "__main__":
    main(*sys.argv[1:2])
