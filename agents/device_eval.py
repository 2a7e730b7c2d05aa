"""Evaluation of a JAX policy as one jitted loop on the env's device (no host round trip per step).

`agents.evaluate.evaluate_policy` steps the env through the SB3 adapter and copies observations,
rewards and infos to the host every step: on a GPU that costs milliseconds a step and dominated
the JAX agents' wall time (12.9 of 28 s on an H100). Here the policy, the env step and the
bookkeeping run inside one `lax.while_loop`; only three numbers come back. The episodes are the
same: the first episode of each of `n_episodes` envs seeded with `seed`, and the same counting
(`tests/agents/test_jax_training.py` checks both give equal results).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp

from agents.jax_policy import PolicySpec, RunningStats, deterministic_action
from crazyflow_envs import core
from crazyflow_envs.policies import flatten_obs


@dataclasses.dataclass(frozen=True)
class DeviceEvaluator:
    """`evaluator(actor_params, obs_stats) -> {success_rate, mean_return, mean_length, episodes}`."""

    run: Any  # jitted (actor_params, obs_stats) -> (success rate, mean return, mean length)
    n_episodes: int

    def compile(self, actor_params: Any, stats: RunningStats) -> None:  # noqa: ANN401
        """Compile the loop for parameters shaped like these (arrays or `jax.ShapeDtypeStruct`s) without running it."""
        self.run.trace(actor_params, stats).lower().compile()

    def __call__(self, actor_params: Any, stats: RunningStats) -> dict[str, float]:  # noqa: ANN401
        """Run the episodes with the deterministic policy of these parameters."""
        success, ret, length = jax.device_get(self.run(actor_params, stats))
        return {"success_rate": float(success), "mean_return": float(ret), "mean_length": float(length),
                "episodes": int(self.n_episodes)}  # fmt: skip


def make_device_evaluator(
    spec: PolicySpec, env_id: str, n_episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None
) -> DeviceEvaluator:
    """The evaluator of `spec`'s policy on `n_episodes` envs of `env_id` seeded with `seed`.

    The env is built and reset once; every call starts from that same reset state, so repeated
    evaluations of one run see the same episodes. The loop is compiled on the first call, or
    ahead of it by `DeviceEvaluator.compile`.
    """
    env = gymnasium.make_vec(env_id, num_envs=n_episodes, autoreset_mode="SameStep", **(env_kwargs or {})).unwrapped
    env.reset(seed=seed)
    cfg, start, default_sim = env.cfg, env.state, env.sim.default_data
    cap = cfg.max_episode_steps + 1
    zeros = jnp.zeros(n_episodes)

    # The start state and the default sim are constants of the program: passed as arguments
    # instead, the loop took 1.15x as long to compile (BENCHMARKS.md, "Tenth session").
    @jax.jit
    def run(actor_params: Any, stats: RunningStats) -> tuple[jax.Array, jax.Array, jax.Array]:  # noqa: ANN401
        def step(carry: tuple) -> tuple:
            t, state, obs, finished, success, returns, lengths = carry
            action = deterministic_action(spec, actor_params, stats, obs)
            state, (obs_d, reward, terminated, truncated, info) = core.step(cfg, state, default_sim, action)
            done = terminated | truncated
            ending = done & ~finished
            return (
                t + 1, state, flatten_obs(obs_d, spec.obs_keys), finished | done,
                success | (ending & info["is_success"]), returns + jnp.where(finished, 0.0, reward),
                lengths + ~finished,
            )  # fmt: skip

        def running(carry: tuple) -> jax.Array:
            return (carry[0] < cap) & ~jnp.all(carry[3])

        obs = flatten_obs(core.observe(cfg, start), spec.obs_keys)
        init = (0, start, obs, zeros.astype(bool), zeros.astype(bool), zeros, zeros.astype(jnp.int32))
        _, _, _, _, success, returns, lengths = jax.lax.while_loop(running, step, init)
        return success.mean(), returns.mean(), lengths.mean()

    return DeviceEvaluator(run, n_episodes)
