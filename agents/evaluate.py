"""Evaluate a policy over N episodes run as one batch; `python -m agents.evaluate run_dir=PATH`."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np

from agents.checkpoint import Policy, load_run_policy
from agents.episodes import FirstEpisodes
from agents.vec_env import SB3VecEnv, make_sb3_vec_env


def evaluate_policy(
    policy: Policy, env_id: str, n_episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
) -> dict[str, float]:  # fmt: skip
    """Success rate, mean return and mean length of the first episode of `n_episodes` parallel envs.

    Args:
        policy: maps a batch of flat observations (n, obs_dim) to actions (n, 4).
        env_id: registered env id.
        n_episodes: number of episodes (= parallel envs).
        seed: seed of the evaluation envs; use one the training never saw.
        env_kwargs: env keyword arguments (as in training).
        max_steps: step cap (default: the env's episode length + 1).

    """
    env = make_eval_env(env_id, n_episodes, env_kwargs)
    try:
        return run_episodes(policy, env, seed, max_steps)
    finally:
        env.close()


def make_eval_env(env_id: str, n_episodes: int, env_kwargs: dict[str, Any] | None = None) -> SB3VecEnv:
    """The env `evaluate_policy` runs `n_episodes` episodes in; `run_episodes` can reuse it for each evaluation."""
    return make_sb3_vec_env(env_id, n_episodes, **(env_kwargs or {}))


def run_episodes(policy: Policy, env: SB3VecEnv, seed: int, max_steps: int | None = None) -> dict[str, float]:
    """`evaluate_policy` in a given env: every world reset with `seed`, one episode each.

    The reset with `seed` sets every world's state, so an env reused from one evaluation to the
    next gives what a new one would; reusing it saves building the env and tracing its first step.
    """
    episodes = FirstEpisodes(env.num_envs)
    cap = max_steps or env.env.cfg.max_episode_steps + 1
    env.seed(seed)
    obs = env.reset()
    for _ in range(cap):
        obs, reward, dones, infos = env.step(policy(obs))
        success = np.zeros(env.num_envs, bool)
        for i in np.flatnonzero(dones & ~episodes.finished):  # the infos of episodes that count, only
            success[i] = infos[i]["is_success"]
        episodes.add(reward, dones, success)
        if episodes.done:
            break
    return episodes.result()


def main(argv: list[str]) -> int:
    """CLI: `run_dir=PATH [checkpoint=FILE] [episodes=N] [seed=S]`."""
    args = dict(a.split("=", 1) for a in argv if "=" in a)
    bad = [a for a in argv if "=" not in a] + sorted(set(args) - {"run_dir", "checkpoint", "episodes", "seed"})
    if bad or not ({"run_dir", "checkpoint"} & set(args)):
        print("usage: python -m agents.evaluate run_dir=PATH [checkpoint=FILE] [episodes=N] [seed=S]", file=sys.stderr)
        return 2
    try:
        policy, settings = load_run_policy(args.get("run_dir"), args.get("checkpoint"))
        result = evaluate_policy(
            policy, settings["env"]["id"], int(args.get("episodes", 100)), int(args.get("seed", 2**20)),
            settings["env"].get("kwargs") or {},
        )  # fmt: skip
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(result | {"env": settings["env"]["id"], "agent": settings["agent"]["name"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
