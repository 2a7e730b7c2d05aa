"""Analytic policy gradient: backpropagate the task reward through short horizons of the differentiable sim.

Each iteration unrolls the deterministic policy for `horizon` env steps from the current env
states with `core.physics_step` and `core.evaluate` (no reset inside), differentiates the mean
discounted reward with `jax.grad` and takes one clipped Adam step (APG, as in Brax's `apg`, or
SHAC without the critic). Rewards after a world's episode ended inside the segment are masked
out. Resets happen after the segment on stopped-gradient states, so the gradient never flows
through a reset. Far from the floor the sim is smooth; on it, the floor clip zeroes velocity and
with it the gradient, which is why the reward shaping of the hover and goal tasks keeps drones in
the air.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from agents.device_eval import Rollout, policy_rollout
from agents.jax_policy import PolicySpec, RunningStats, init_networks, init_stats, normalize, update_stats
from crazyflow_envs import core, draws
from crazyflow_envs.policies import flatten_obs
from sim.state import SimData
from sim.structs import pytree_dataclass


@dataclasses.dataclass(frozen=True)
class APGConfig:
    """APG hyperparameters (`agent.kwargs` of `agent=apg`, plus the shared agent fields).

    Attributes:
        horizon: env steps differentiated per update (truncated backpropagation horizon).
        gamma: discount inside the horizon.
        max_grad_norm: global gradient-norm clip.
        learning_rate: Adam step size.
        net_arch: hidden sizes of the actor.
        activation: hidden activation.
        norm_obs: normalise observations with running statistics (not differentiated).
        clip_obs: clip of normalised observations.
        action_noise: std of Gaussian noise added to the actions during training (exploration).

    """

    horizon: int = 32
    gamma: float = 0.99
    max_grad_norm: float = 1.0
    learning_rate: float = 1e-3
    net_arch: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    norm_obs: bool = True
    clip_obs: float = 10.0
    action_noise: float = 0.0


@pytree_dataclass
class APGState:
    """Learner and env state carried from one iteration to the next."""

    params: Any  # actor parameters
    opt_state: Any
    obs_stats: RunningStats
    env: core.EnvState
    key: jax.Array


@dataclasses.dataclass(frozen=True)
class APG:
    """An APG learner bound to one env configuration; `init` and `iteration` are pure and jittable."""

    cfg: APGConfig
    env_cfg: core.EnvConfig
    obs_keys: tuple[str, ...]
    n_envs: int

    @property
    def steps_per_iteration(self) -> int:
        """Env steps simulated per iteration."""
        return self.cfg.horizon * self.n_envs

    def spec(self, obs_dim: int) -> PolicySpec:
        """Policy spec of this learner's actor."""
        c = self.cfg
        return PolicySpec("apg", self.obs_keys, obs_dim, tuple(c.net_arch), c.activation, True, c.norm_obs, c.clip_obs)

    def _spec(self) -> PolicySpec:
        return self.spec(0)

    def _optimizer(self) -> optax.GradientTransformation:
        c = self.cfg
        # zero_nans: a world that diverges inside the segment must not poison the update.
        return optax.chain(optax.zero_nans(), optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.learning_rate))

    def _obs(self, env_state: core.EnvState) -> jax.Array:
        return flatten_obs(core.observe(self.env_cfg, env_state), self.obs_keys)

    def init(self, key: jax.Array, env_state: core.EnvState) -> APGState:
        """Fresh actor, optimiser and statistics for an env state that has been reset."""
        obs = self._obs(env_state)
        k_actor, key = jax.random.split(key)
        params = init_networks(k_actor, {"actor": self._spec().actor()}, obs.shape[1])["actor"]
        return APGState(
            params, self._optimizer().init(params), update_stats(init_stats(obs.shape[1]), obs), env_state, key
        )

    def _act(self, params: Any, stats: RunningStats, obs: jax.Array) -> jax.Array:
        x = normalize(stats, obs, self.cfg.clip_obs) if self.cfg.norm_obs else obs
        return jnp.tanh(self._spec().actor().apply(params, x))

    def unroll(
        self, params: Any, stats: RunningStats, env_state: core.EnvState, key: jax.Array
    ) -> tuple[jax.Array, tuple[core.EnvState, dict[str, jax.Array]]]:
        """(loss, (final env state, per-step data)) of one differentiable `horizon`-step segment."""
        c = self.cfg

        def body(carry: tuple, k: jax.Array) -> tuple[tuple, dict]:
            state, alive, discount = carry
            action = self._act(params, stats, self._obs(state))
            if c.action_noise > 0:
                action = jnp.clip(action + c.action_noise * draws.normal(k, action.shape), -1.0, 1.0)
            stepped, out = core.evaluate(self.env_cfg, state, core.physics_step(self.env_cfg, state, action), action)
            ended = out["terminated"] | out["truncated"]
            reward = jnp.where(alive, out["reward"], 0.0)
            data = {"reward": reward * discount, "raw_reward": reward, "alive": alive, "ended": ended & alive,
                    "success": ended & alive & out["info"]["is_success"]}  # fmt: skip
            return (stepped, alive & ~ended, discount * c.gamma), data

        alive0 = jnp.ones(self.n_envs, bool)
        (final, _, _), data = jax.lax.scan(
            body, (env_state, alive0, jnp.float32(1.0)), jax.random.split(key, c.horizon)
        )
        loss = -jnp.sum(data["reward"]) / (self.n_envs * c.horizon)
        return loss, (final, data)

    def iteration(self, state: APGState, default_sim: SimData) -> tuple[APGState, dict[str, jax.Array]]:
        """One differentiable segment, one clipped Adam step, then reset the worlds whose episode ended."""
        key, k_noise = jax.random.split(state.key)
        grad_fn = jax.value_and_grad(self.unroll, has_aux=True)
        (loss, (final, data)), grads = grad_fn(state.params, state.obs_stats, state.env, k_noise)
        updates, opt_state = self._optimizer().update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        final = jax.lax.stop_gradient(final)
        ended = jnp.any(data["ended"], axis=0) | ~core.is_finite(final.sim)
        env = core.reset_worlds(self.env_cfg, final, default_sim, ended)
        stats = update_stats(state.obs_stats, self._obs(env)) if self.cfg.norm_obs else state.obs_stats
        n_ended = jnp.sum(data["ended"])
        metrics = {
            "loss": loss,
            "grad_norm": optax.tree.norm(grads),
            "mean_reward": jnp.sum(data["raw_reward"]) / jnp.maximum(jnp.sum(data["alive"]), 1),
            "episodes": n_ended,
            "train_success": jnp.sum(data["success"]) / jnp.maximum(n_ended, 1),
        }
        return APGState(params, opt_state, stats, env, key), metrics

    def programs(self, on_lowered: Callable[[], None] = lambda: None) -> tuple[Callable, Rollout]:
        """(iteration, evaluation rollout) as the trainer runs them: the jitted iteration, the policy's own rollout.

        `on_lowered` is called at once: the evaluation's rollout is a program of its own, which
        may compile beside the iteration's. `iteration.compile(state, default_sim)` compiles it
        ahead of its first call, from arrays or from their `jax.ShapeDtypeStruct`s (with shardings).
        """
        on_lowered()
        jitted = jax.jit(self.iteration)

        def iteration(state: APGState, default_sim: SimData) -> tuple[APGState, dict[str, jax.Array]]:
            return jitted(state, default_sim)

        iteration.compile = lambda state, default_sim: jitted.trace(state, default_sim).lower().compile()
        return iteration, policy_rollout(self._spec(), self.actor_params, self.env_cfg)

    def actor_params(self, state: APGState) -> tuple[Any, RunningStats]:
        """(actor parameters, observation statistics) for the deterministic policy."""
        return state.params, state.obs_stats


def make_apg(cfg: APGConfig, env_cfg: core.EnvConfig, obs_keys: tuple[str, ...], n_envs: int) -> APG:
    """An APG learner; raises ValueError for a horizon < 1."""
    if cfg.horizon < 1:
        raise ValueError(f"apg horizon must be >= 1, got {cfg.horizon}")
    return APG(cfg, env_cfg, tuple(obs_keys), int(n_envs))
