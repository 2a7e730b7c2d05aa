"""SB3 `VecEnv` over a `BatchedSwarmEnv`: every (world, drone) is one entry, for parameter-sharing PPO.

Entry `w * n_drones + d` is drone d of world w. SB3's contract holds per entry: a 4-tuple step,
same-step reset, `terminal_observation` and `TimeLimit.truncated` in the infos of finished entries.

Dead drones stay in the batch, masked: after the step a drone crashes in (done, with its real last
observation), its entry is padding until the world's episode ends: zero observation, zero reward,
`info["masked"] = True`, action ignored. When the world ends, padding entries are done too, with a
zero terminal observation and `TimeLimit.truncated` False, so the value of the padding state is
learnt as exactly 0 and no return leaks across episodes. (A VecMonitor counts that padding
stretch as one zero-return episode; `evaluate_swarm` reports per-world numbers instead.)
Do not route through SuperSuit: its vector path ignores seeds and loses the truncation flag.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from agents.callbacks import EvalSuccessCallback
from agents.vec_env import BatchedVecEnv
from crazyflow_envs.swarm import BatchedSwarmEnv

#: `env.name` of the training config that selects the swarm (configs/env/swarm.yaml).
SWARM_ENV_NAME = "swarm"


class SwarmSB3VecEnv(BatchedVecEnv):
    """SB3 view of a `BatchedSwarmEnv` with autoreset: num_envs = num_worlds * n_drones.

    Args:
        env: the batched swarm env (must have autoreset on).

    """

    def __init__(self, env: BatchedSwarmEnv) -> None:
        if not env.cfg.autoreset:
            raise ValueError("SwarmSB3VecEnv needs a BatchedSwarmEnv with autoreset=True")
        self.env = env
        self.n_worlds, self.n_drones = env.num_worlds, env.n_drones
        super().__init__(self.n_worlds * self.n_drones, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None
        self._needs_reset = True
        self.alive = np.zeros(self.num_envs, bool)  # entries whose drone acts at the next step
        self.last_info: dict[str, Any] = {}

    def reset(self) -> np.ndarray:
        """Reset every world; uses the seed given to `seed()` once."""
        obs, info = self.env.reset(seed=self._seed)
        self._seed = None
        self._needs_reset = False
        self.alive = info["alive"].reshape(-1)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.reshape(self.num_envs, -1).copy()  # writable, as PyTorch expects

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions (num_envs, 4) for `step_wait`."""
        actions = np.asarray(actions, dtype=np.float32)
        if actions.size != self.num_envs * 4:
            raise ValueError(f"actions must have shape ({self.num_envs}, 4), got {actions.shape}")
        self._actions = actions.reshape(self.n_worlds, self.n_drones, 4)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step all worlds; finished worlds are reset in the same step."""
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        self.last_info = info  # the batched (W, D) info, for evaluation
        n = self.num_envs
        was_alive = info["was_alive"].reshape(n)
        world_done = np.repeat(info["world_done"], self.n_drones)
        padding_end = world_done & ~was_alive
        dones = terminated.reshape(n) | truncated.reshape(n) | padding_end
        final_obs = info["final_obs"].reshape(n, -1)
        success = np.repeat(info["is_success"], self.n_drones)
        infos: list[dict[str, Any]] = [{"masked": not a} for a in was_alive]
        for i in np.flatnonzero(dones):  # SB3's per-entry dicts; only finished entries carry more
            infos[i] |= {
                "terminal_observation": final_obs[i],
                "TimeLimit.truncated": bool(truncated.reshape(n)[i]),
                "is_success": bool(success[i]),
            }
        self.alive = np.where(world_done, True, info["alive"].reshape(n))
        return obs.reshape(n, -1).copy(), reward.reshape(n).astype(np.float32), dones, infos

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        """Seed the next `reset()` (the batch shares one key, so one seed seeds all entries)."""
        self._seed = seed
        return [seed] * self.num_envs


def make_swarm_sb3_vec_env(num_worlds: int, seed: int | None = None, **env_kwargs: Any) -> SwarmSB3VecEnv:  # noqa: ANN401
    """Build an SB3 `VecEnv` over `num_worlds` swarm worlds (`env_kwargs` as `BatchedSwarmEnv`)."""
    if "autoreset" in env_kwargs:
        raise ValueError("autoreset is fixed to True for SB3")
    vec = SwarmSB3VecEnv(BatchedSwarmEnv(num_worlds, autoreset=True, **env_kwargs))
    vec.seed(seed)
    return vec


def evaluate_swarm(
    policy: Callable[[np.ndarray], np.ndarray], n_episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None
) -> dict[str, float]:
    """Run the first episode of `n_episodes` worlds at once; per-world success and collision counts.

    Args:
        policy: maps flat observations (n_entries, obs_dim) to actions (n_entries, 4).
        n_episodes: worlds, one episode each.
        seed: seed of the evaluation worlds (use one training never saw).
        env_kwargs: `BatchedSwarmEnv` keywords, as in training.

    Returns:
        success_rate (formation held at the episode's end), collisions_per_episode (drones that hit
        another drone or the floor), crashes_per_episode (any termination), mean_return (per drone).

    """
    env = make_swarm_sb3_vec_env(n_episodes, seed=seed, **(env_kwargs or {}))
    d = env.n_drones
    obs = env.reset()
    finished = np.zeros(n_episodes, bool)
    success = np.zeros(n_episodes, bool)
    collisions, crashes, returns = np.zeros(n_episodes), np.zeros(n_episodes), np.zeros(n_episodes)
    for _ in range(env.env.max_episode_steps + 1):
        obs, reward, _, _ = env.step(policy(obs))
        info = env.last_info
        live = ~finished
        hit = (info["collision_drone"] | info["collision_floor"]).sum(-1)
        collisions += np.where(live, hit, 0)
        crashes += np.where(live, info["was_alive"].sum(-1) - info["alive"].sum(-1), 0)
        returns += np.where(live, reward.reshape(n_episodes, d).sum(-1) / d, 0.0)
        ended = info["world_done"] & live
        success[ended] = info["is_success"][ended]
        finished |= ended
        if finished.all():
            break
    env.close()
    return {
        "success_rate": float(success.mean()),
        "collisions_per_episode": float(collisions.mean()),
        "crashes_per_episode": float(crashes.mean()),
        "mean_return": float(returns.mean()),
        "episodes": int(n_episodes),
    }


class SwarmEvalCallback(EvalSuccessCallback):
    """`agents.callbacks.EvalSuccessCallback` evaluating with `evaluate_swarm` (`env_id` is unused)."""

    def run_evaluation(self, policy: Callable[[np.ndarray], np.ndarray]) -> dict[str, Any]:
        """Formation success, collisions and mean return of `policy` on the held-out seed."""
        return evaluate_swarm(policy, self.n_episodes, self.eval_seed, self.env_kwargs)


def main(argv: list[str]) -> int:
    """CLI: `python -m agents.swarm_vec_env run_dir=PATH [checkpoint=FILE] [episodes=N] [seed=S]`.

    Prints the trained policy's and the zero-action baseline's evaluation as JSON lines; the policy
    is the run's final model, or `checkpoint` (a file such as RUN/best_model.zip).
    """
    import json
    import sys

    from agents.checkpoint import load_run_policy

    args = dict(a.split("=", 1) for a in argv if "=" in a)
    if "run_dir" not in args or set(args) - {"run_dir", "checkpoint", "episodes", "seed"}:
        print("usage: python -m agents.swarm_vec_env run_dir=PATH [checkpoint=FILE] [episodes=N] [seed=S]",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        policy, settings = load_run_policy(args["run_dir"], args.get("checkpoint"))
        kwargs, n = settings["env"].get("kwargs") or {}, int(args.get("episodes", 100))
        seed = int(args.get("seed", 2**20))
        zero = lambda o: np.zeros((len(o), 4), np.float32)  # noqa: E731
        policies = {"trained": policy, "zero_action": zero}
        results = [(name, evaluate_swarm(pol, n, seed, kwargs)) for name, pol in policies.items()]
    except ValueError as e:  # a bad path, checkpoint or number: one line, no traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    for name, result in results:
        print(json.dumps({"policy": name, "seed": seed} | result), flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
