"""PPO in pure JAX: rollout (`lax.scan` over `core.step`), then GAE and minibatch updates, each one jitted program.

The recipe follows SB3's PPO with VecNormalize so that the two paths are comparable: a Gaussian
policy with a state-independent log std, separate actor and critic MLPs, time-limit bootstrapping
from the final observation, per-minibatch advantage normalisation, running observation
statistics and reward scaling by the running std of the discounted return.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from agents.device_eval import Rollout
from agents.jax_policy import MLP, PolicySpec, RunningStats, init_networks, init_stats, normalize, update_stats
from crazyflow_envs import core, draws
from crazyflow_envs.policies import flatten_obs
from sim.state import SimData
from sim.structs import pytree_dataclass


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (`agent.kwargs` of `agent=ppo_jax`, plus the shared agent fields).

    Attributes:
        n_steps: rollout length per env and iteration [env steps].
        n_epochs: passes over each rollout.
        n_minibatches: minibatches per epoch (minibatch size = n_envs * n_steps / n_minibatches).
        gamma: discount factor.
        gae_lambda: GAE lambda.
        clip_range: PPO ratio clip.
        ent_coef: entropy bonus weight.
        vf_coef: value loss weight.
        max_grad_norm: global gradient-norm clip.
        learning_rate: Adam step size.
        net_arch: hidden sizes of the actor and of the critic.
        activation: hidden activation.
        log_std_init: initial log std of the Gaussian policy.
        norm_obs: normalise observations with running statistics.
        norm_reward: scale rewards by the running std of the discounted return.
        clip_obs: clip of normalised observations.
        clip_reward: clip of scaled rewards.

    """

    n_steps: int = 64
    n_epochs: int = 10
    n_minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    learning_rate: float = 1e-3
    net_arch: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = -1.0
    norm_obs: bool = True
    norm_reward: bool = True
    clip_obs: float = 10.0
    clip_reward: float = 10.0


@pytree_dataclass
class PPOState:
    """Learner and env state carried from one iteration to the next."""

    params: Any  # {"actor", "critic", "log_std"}
    opt_state: Any
    obs_stats: RunningStats
    ret_stats: RunningStats  # statistics of the discounted return, for reward scaling
    ret: jax.Array  # (W,) running discounted return of each env
    env: core.EnvState
    obs: jax.Array  # (W, obs_dim) raw flat observation of the current step
    key: jax.Array


@dataclasses.dataclass(frozen=True)
class PPO:
    """A PPO learner bound to one env configuration; `init` and `iteration` are pure and jittable."""

    cfg: PPOConfig
    env_cfg: core.EnvConfig
    obs_keys: tuple[str, ...]
    n_envs: int

    @property
    def steps_per_iteration(self) -> int:
        """Env steps collected per iteration."""
        return self.cfg.n_steps * self.n_envs

    def spec(self, obs_dim: int) -> PolicySpec:
        """Policy spec of this learner's actor."""
        c = self.cfg
        return PolicySpec(
            "ppo_jax", self.obs_keys, obs_dim, tuple(c.net_arch), c.activation, False, c.norm_obs, c.clip_obs
        )

    def _nets(self) -> tuple[MLP, MLP]:
        c = self.cfg
        return MLP(c.net_arch, 4, c.activation, 0.01), MLP(c.net_arch, 1, c.activation, 1.0)

    def _optimizer(self) -> optax.GradientTransformation:
        return optax.chain(
            optax.clip_by_global_norm(self.cfg.max_grad_norm), optax.adam(self.cfg.learning_rate, eps=1e-5)
        )

    def init(self, key: jax.Array, env_state: core.EnvState) -> PPOState:
        """Fresh networks, optimiser and statistics for an env state that has been reset."""
        obs = flatten_obs(core.observe(self.env_cfg, env_state), self.obs_keys)
        k_nets, key = jax.random.split(key)
        actor, critic = self._nets()
        params = init_networks(k_nets, {"actor": actor, "critic": critic}, obs.shape[1])
        params["log_std"] = jnp.full(4, self.cfg.log_std_init, jnp.float32)
        obs_stats = update_stats(init_stats(obs.shape[1]), obs)
        return PPOState(
            params=params, opt_state=self._optimizer().init(params), obs_stats=obs_stats, ret_stats=init_stats(()),
            ret=jnp.zeros(self.n_envs), env=env_state, obs=obs, key=key,
        )  # fmt: skip

    def _norm(self, stats: RunningStats, obs: jax.Array) -> jax.Array:
        return normalize(stats, obs, self.cfg.clip_obs) if self.cfg.norm_obs else obs

    def _value(self, params: Any, obs_n: jax.Array) -> jax.Array:
        return self._nets()[1].apply(params["critic"], obs_n)[..., 0]

    def _rollout_step(
        self, state: PPOState, default_sim: SimData, learn: jax.Array
    ) -> tuple[PPOState, dict[str, jax.Array]]:
        c, actor = self.cfg, self._nets()[0]
        obs_n = self._norm(state.obs_stats, state.obs)
        key, k_act = jax.random.split(state.key)
        mean = actor.apply(state.params["actor"], obs_n)
        std = jnp.exp(state.params["log_std"])
        action = mean + jnp.where(learn, std * draws.normal(k_act, mean.shape), 0.0)
        env, (obs_d, reward, terminated, truncated, info) = core.step(self.env_cfg, state.env, default_sim, action)
        obs = flatten_obs(obs_d, self.obs_keys)
        obs_stats = state.obs_stats
        if c.norm_obs:
            updated = update_stats(state.obs_stats, obs)
            obs_stats = jax.tree.map(lambda new, old: jnp.where(learn, new, old), updated, state.obs_stats)
        ended = terminated | truncated
        ret = state.ret * c.gamma + reward
        ret_stats = update_stats(state.ret_stats, ret) if c.norm_reward else state.ret_stats
        scaled = (
            jnp.clip(reward / jnp.sqrt(ret_stats.var + 1e-8), -c.clip_reward, c.clip_reward)
            if c.norm_reward
            else reward
        )
        # A time-limit end is not a real end: bootstrap from the value of the final observation (as SB3).
        final_obs = self._norm(obs_stats, flatten_obs(info["final_obs"], self.obs_keys))
        scaled = scaled + c.gamma * jnp.where(truncated, self._value(state.params, final_obs), 0.0)
        out = {
            "obs": obs_n, "action": action, "logp": _gauss_logp(action, mean, state.params["log_std"]),
            "value": self._value(state.params, obs_n), "reward": scaled, "done": ended,
            "raw_reward": reward, "success": ended & info["final_info"]["is_success"], "ended": ended,
        }  # fmt: skip
        new = state.replace(obs=obs, env=env, key=key, obs_stats=obs_stats, ret_stats=ret_stats)
        return new.replace(ret=jnp.where(ended, 0.0, ret)), out

    def _gae(self, batch: dict[str, jax.Array], last_value: jax.Array) -> tuple[jax.Array, jax.Array]:
        c = self.cfg

        def backward(carry: tuple, t: dict) -> tuple[tuple, jax.Array]:
            adv, next_value = carry
            not_done = 1.0 - t["done"].astype(jnp.float32)
            delta = t["reward"] + c.gamma * next_value * not_done - t["value"]
            adv = delta + c.gamma * c.gae_lambda * not_done * adv
            return (adv, t["value"]), adv

        xs = {k: batch[k] for k in ("done", "reward", "value")}
        _, adv = jax.lax.scan(backward, (jnp.zeros_like(last_value), last_value), xs, reverse=True)
        return adv, adv + batch["value"]

    def _loss(self, params: Any, mb: dict[str, jax.Array]) -> tuple[jax.Array, dict[str, jax.Array]]:
        c = self.cfg
        mean = self._nets()[0].apply(params["actor"], mb["obs"])
        logp = _gauss_logp(mb["action"], mean, params["log_std"])
        ratio = jnp.exp(logp - mb["logp"])
        adv = (mb["adv"] - mb["adv"].mean()) / (mb["adv"].std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - c.clip_range, 1 + c.clip_range) * adv).mean()
        vf = jnp.mean((self._value(params, mb["obs"]) - mb["ret"]) ** 2)
        entropy = jnp.sum(params["log_std"] + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
        loss = pg + c.vf_coef * vf - c.ent_coef * entropy
        return loss, {"policy_loss": pg, "value_loss": vf, "approx_kl": jnp.mean((ratio - 1) - jnp.log(ratio))}

    def _update(self, state: PPOState, batch: dict[str, jax.Array]) -> tuple[PPOState, dict[str, jax.Array]]:
        c, opt = self.cfg, self._optimizer()
        n = self.steps_per_iteration
        flat = jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]), batch)

        def minibatch(carry: tuple, idx: jax.Array) -> tuple[tuple, dict]:
            params, opt_state = carry
            mb = jax.tree.map(lambda x: x[idx], flat)
            grads, metrics = jax.grad(self._loss, has_aux=True)(params, mb)
            updates, opt_state = opt.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), metrics

        def epoch(carry: tuple, key: jax.Array) -> tuple[tuple, dict]:
            perm = jax.random.permutation(key, n).reshape(c.n_minibatches, -1)
            return jax.lax.scan(minibatch, carry, perm)

        key, k_epochs = jax.random.split(state.key)
        (params, opt_state), metrics = jax.lax.scan(
            epoch, (state.params, state.opt_state), jax.random.split(k_epochs, c.n_epochs)
        )
        return state.replace(params=params, opt_state=opt_state, key=key), jax.tree.map(lambda m: m[-1, -1], metrics)

    def rollout(self, state: PPOState, default_sim: SimData, learn: jax.Array) -> tuple[PPOState, dict[str, jax.Array]]:
        """`n_steps` steps in every env: (state after them, per-step batch (n_steps, W, ...)).

        `learn` (a bool array) True is training: Gaussian exploration, and the observation
        statistics follow the observations. False is the evaluation's deterministic policy (the
        mean action), statistics fixed; the same compiled program serves both.
        """
        return jax.lax.scan(lambda s, _: self._rollout_step(s, default_sim, learn), state, length=self.cfg.n_steps)

    def update(self, state: PPOState, batch: dict[str, jax.Array]) -> tuple[PPOState, dict[str, jax.Array]]:
        """GAE of a rollout's batch, then the epochs of minibatch updates; (state, metrics)."""
        last_value = self._value(state.params, self._norm(state.obs_stats, state.obs))
        batch["adv"], batch["ret"] = self._gae(batch, last_value)
        train_keys = ("obs", "action", "logp", "adv", "ret")
        state, metrics = self._update(state, {k: batch[k] for k in train_keys})
        n_ended = jnp.sum(batch["ended"])
        metrics |= {
            "mean_reward": jnp.mean(batch["raw_reward"]),
            "episodes": n_ended,
            "train_success": jnp.sum(batch["success"]) / jnp.maximum(n_ended, 1),
        }
        return state, metrics

    def iteration(self, state: PPOState, default_sim: SimData) -> tuple[PPOState, dict[str, jax.Array]]:
        """Collect `n_steps` steps in every env, compute GAE and run the epochs of minibatch updates."""
        return self.update(*self.rollout(state, default_sim, jnp.bool_(True)))

    def programs(self, on_lowered: Callable[[], None] = lambda: None) -> tuple[Callable, Rollout]:
        """(iteration, evaluation rollout) as the trainer runs them, both on one jitted `rollout`.

        The iteration is two programs, the rollout and the update, so that the evaluation
        (`agents.device_eval`) runs the training's compiled rollout instead of compiling the env
        step a second time. `on_lowered` is called once, when the first call has traced the
        rollout and XLA starts compiling it: work started then runs beside the compile.
        `iteration.compile(state, default_sim)` compiles it ahead of its first call, from arrays
        or from their `jax.ShapeDtypeStruct`s (with shardings).
        """
        rollout, update = jax.jit(self.rollout), jax.jit(self.update)
        learn, deterministic = np.bool_(True), np.bool_(False)
        compiled = False

        def compile_iteration(state: Any, default_sim: Any) -> None:  # noqa: ANN401
            nonlocal compiled
            compile_chain(rollout, update, state, default_sim, learn, on_lowered=on_lowered)
            compiled = True

        def iteration(state: PPOState, default_sim: SimData) -> tuple[PPOState, dict[str, jax.Array]]:
            if not compiled:
                compile_iteration(state, default_sim)
            return update(*rollout(state, default_sim, learn))

        iteration.compile = compile_iteration

        def evaluation(state: PPOState, env_state: core.EnvState, obs: jax.Array, default_sim: SimData) -> tuple:
            # Reward scaling's running return: unused here, shaped and placed like these envs' arrays
            # (an argument placed otherwise would make jit compile the rollout again).
            ret = jax.device_put(np.zeros(obs.shape[0], np.float32), obs.sharding)
            state, batch = rollout(state.replace(env=env_state, obs=obs, ret=ret), default_sim, deterministic)
            return state.env, state.obs, {"reward": batch["raw_reward"], "ended": batch["ended"],
                                          "success": batch["success"]}  # fmt: skip

        return iteration, Rollout(evaluation, self.cfg.n_steps)

    def actor_params(self, state: PPOState) -> tuple[Any, RunningStats]:
        """(actor parameters, observation statistics) for the deterministic policy."""
        return state.params["actor"], state.obs_stats


def compile_chain(first: Any, second: Any, *args: Any, on_lowered: Callable[[], None] = lambda: None) -> None:  # noqa: ANN401
    """Compile the jitted `first` for `args` (arrays or shapes) and the jitted `second` for its outputs, both at once.

    XLA's compiler releases the GIL, so `second` compiles in a thread beside `first` instead of
    after its first call; both executables land in jit's caches, and `second(*first(*args))`
    then compiles nothing (BENCHMARKS.md, "Fourteenth session"). `on_lowered()` runs once `first`
    is traced and lowered, before XLA compiles it.
    """
    lowered = first.trace(*args).lower()
    on_lowered()
    shardings = [x.sharding for x in jax.tree.leaves(args) if getattr(x, "sharding", None) is not None]
    devices = {d for sharding in shardings for d in sharding.device_set}
    if len(devices) != 1:  # outputs laid out by XLA's sharding propagation: compiled on first call instead
        lowered.compile()
        return
    # `first`'s outputs as `second` will receive them: committed to that one device.
    on_device = jax.sharding.SingleDeviceSharding(devices.pop())
    outs = jax.tree.map(lambda o: jax.ShapeDtypeStruct(o.shape, o.dtype, sharding=on_device), lowered.out_info)
    with ThreadPoolExecutor(1) as pool:
        beside = pool.submit(lambda: second.trace(*outs).lower().compile())
        lowered.compile()
        beside.result()


def _gauss_logp(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log density of a diagonal Gaussian, summed over the action dimensions."""
    return jnp.sum(-0.5 * ((x - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def make_ppo(cfg: PPOConfig, env_cfg: core.EnvConfig, obs_keys: tuple[str, ...], n_envs: int) -> PPO:
    """A PPO learner; raises ValueError when the rollout does not split into `n_minibatches`."""
    if cfg.n_steps < 1 or cfg.n_epochs < 1 or cfg.n_minibatches < 1:
        raise ValueError(
            f"n_steps, n_epochs and n_minibatches must be >= 1, got {cfg.n_steps}, {cfg.n_epochs}, {cfg.n_minibatches}"
        )
    if (cfg.n_steps * n_envs) % cfg.n_minibatches:
        raise ValueError(
            f"n_steps * num_envs = {cfg.n_steps * n_envs} is not divisible by n_minibatches={cfg.n_minibatches}"
        )
    if env_cfg.autoreset_mode != core.SAME_STEP:
        raise ValueError("ppo_jax needs an env with autoreset_mode='SameStep'")
    return PPO(cfg, env_cfg, tuple(obs_keys), int(n_envs))
