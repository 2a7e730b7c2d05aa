"""Evaluation of a JAX policy on the env's device, in rollouts of a fixed number of steps.

`agents.evaluate.evaluate_policy` steps the env through the SB3 adapter and copies observations,
rewards and infos to the host every step: on a GPU that costs milliseconds a step and dominated
the JAX agents' wall time (12.9 of 28 s on an H100). Here the deterministic policy and the env
run on the device in rollouts of `Rollout.steps` env steps; per rollout only the reward, end and
success flags, (steps, W) each, come back, and the host counts the first episode of every env.
The episodes are the same as the host evaluation's: the first episode of each of `n_episodes`
envs seeded with `seed`, and the same counting (`tests/agents/test_jax_training.py` checks both
give equal results).

A learner whose training already compiles a rollout of the env (`agents.ppo_jax`) evaluates with
that same program (its policy noise and statistics updates switched off by an argument), so the
env step, most of a training program's size, is compiled once per run instead of twice.
`policy_rollout` is the rollout for every other learner: a jitted scan of the deterministic
policy, compiled ahead by `DeviceEvaluator.compile` while the learner's own program compiles.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import gymnasium
import jax

from agents.episodes import FirstEpisodes
from agents.jax_policy import PolicySpec, deterministic_action
from crazyflow_envs import core
from crazyflow_envs.policies import flatten_obs
from sim.state import SimData


@dataclasses.dataclass(frozen=True)
class Rollout:
    """`fn(learner_state, env_state, obs, default_sim) -> (env_state, obs, data)`: `steps` env steps.

    `obs` is the flat raw observation (W, obs_dim); `data` holds "reward", "ended" and "success",
    each (steps, W): the env's reward, whether an episode ended at that step, and whether it ended
    in success. The policy is the deterministic one of `learner_state`. `program` is the jitted
    function to compile ahead of the first evaluation, None where training compiles it anyway.
    """

    fn: Callable[[Any, core.EnvState, jax.Array, SimData], tuple[core.EnvState, jax.Array, dict[str, jax.Array]]]
    steps: int
    program: Any = None


def policy_rollout(
    spec: PolicySpec, actor_params: Callable[[Any], tuple], env_cfg: core.EnvConfig, steps: int = 64
) -> Rollout:
    """The deterministic policy of `spec` (parameters `actor_params(learner_state)`) as one jitted scan."""

    @jax.jit
    def run(state: Any, env_state: core.EnvState, obs: jax.Array, default_sim: SimData) -> tuple:  # noqa: ANN401
        params, stats = actor_params(state)

        def step(carry: tuple, _: None) -> tuple[tuple, dict[str, jax.Array]]:
            env_state, obs = carry
            action = deterministic_action(spec, params, stats, obs)
            env_state, (obs_d, reward, terminated, truncated, info) = core.step(env_cfg, env_state, default_sim, action)
            ended = terminated | truncated
            data = {"reward": reward, "ended": ended, "success": ended & info["is_success"]}
            return (env_state, flatten_obs(obs_d, spec.obs_keys)), data

        (env_state, obs), data = jax.lax.scan(step, (env_state, obs), length=steps)
        return env_state, obs, data

    return Rollout(run, steps, run)


@dataclasses.dataclass(frozen=True)
class DeviceEvaluator:
    """`evaluator(learner_state) -> {success_rate, mean_return, mean_length, episodes}`."""

    rollout: Rollout
    start: core.EnvState
    start_obs: jax.Array
    default_sim: SimData
    max_steps: int  # no episode is counted past this many steps
    n_episodes: int

    def compile(self, learner_state: Any) -> None:  # noqa: ANN401
        """Compile the rollout for a learner state shaped like this one without running it (if it has its own)."""
        if self.rollout.program is not None:
            self.rollout.program.trace(learner_state, self.start, self.start_obs, self.default_sim).lower().compile()

    def __call__(self, learner_state: Any) -> dict[str, float]:  # noqa: ANN401
        """Run the first episode of every env with the deterministic policy of `learner_state`."""
        episodes = FirstEpisodes(self.n_episodes)
        env_state, obs, t = self.start, self.start_obs, 0
        while t < self.max_steps and not episodes.done:
            env_state, obs, data = self.rollout.fn(learner_state, env_state, obs, self.default_sim)
            data = jax.device_get(data)
            for step in range(min(self.rollout.steps, self.max_steps - t)):
                episodes.add(data["reward"][step], data["ended"][step], data["success"][step])
            t += self.rollout.steps
        return episodes.result()


def make_device_evaluator(
    rollout: Rollout, obs_keys: tuple[str, ...], env_id: str, n_episodes: int, seed: int,
    env_kwargs: dict[str, Any] | None = None,
) -> DeviceEvaluator:  # fmt: skip
    """The evaluator of `rollout`'s policy on `n_episodes` envs of `env_id` seeded with `seed`.

    The env is built and reset once; every call starts from that same reset state, so repeated
    evaluations of one run see the same episodes. The rollout steps the env with its own config:
    built from the same id and keyword arguments, the evaluation env behaves the same.
    """
    env = gymnasium.make_vec(env_id, num_envs=n_episodes, autoreset_mode="SameStep", **(env_kwargs or {})).unwrapped
    obs, _ = env.reset(seed=seed)
    # Placed (committed) like the env state's per-world arrays: the rollout then runs the program
    # training compiled (an argument placed otherwise is another program to jit).
    start_obs = jax.device_put(flatten_obs(jax.device_get(obs), obs_keys), env.state.steps.sharding)
    max_steps = env.cfg.max_episode_steps + 1
    return DeviceEvaluator(rollout, env.state, start_obs, env.sim.default_data, max_steps, n_episodes)
