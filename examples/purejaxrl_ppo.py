"""PPO in the PureJaxRL style on the functional ReachPos env: the whole training run is one `jax.jit`.

The env is `crazyflow_envs.functional.make("DroneReachPos-v0")`: one env as pure functions, so
`jax.vmap` over keys gives the batch and the rollout is a `lax.scan` of the vmapped `env.step`
inside the same compiled program as the updates (luchris429/purejaxrl: `ppo_continuous_action.py`
has the same shape). On top of PureJaxRL's recipe it normalises observations and scales rewards
with running statistics (as its `NormalizeVecObservation` / `NormalizeVecReward` wrappers), and
bootstraps time-limit ends from `info["final_obs"]` instead of treating them as crashes.

    python examples/purejaxrl_ppo.py --total-steps 600000 --seed 0

prints progress while it trains, then the success rate and return of the deterministic policy
over fresh episodes.
"""

from __future__ import annotations

import argparse
import time
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from crazyflow_envs import functional

CONFIG = {
    "env_id": "DroneReachPos-v0",
    "num_envs": 256,
    "num_steps": 64,  # rollout length per env and update
    "update_epochs": 10,
    "num_minibatches": 4,
    "lr": 1e-3,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_eps": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "log_std_init": -1.0,
    "clip_obs": 10.0,
    "clip_reward": 10.0,
    "eval_envs": 256,
    "print_every": 5,  # updates between progress lines
}


class ActorCritic(nn.Module):
    """Separate tanh MLPs for the Gaussian mean and the value, and a state-independent log std."""

    action_dim: int
    log_std_init: float = -1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(mean, log_std, value) of observations (..., obs_dim)."""
        ortho = nn.initializers.orthogonal

        def mlp(out: int, scale: float) -> jax.Array:
            h = x
            for _ in range(2):
                h = nn.tanh(nn.Dense(64, kernel_init=ortho(np.sqrt(2)))(h))
            return nn.Dense(out, kernel_init=ortho(scale))(h)

        log_std = self.param("log_std", nn.initializers.constant(self.log_std_init), (self.action_dim,))
        return mlp(self.action_dim, 0.01), log_std, mlp(1, 1.0)[..., 0]


class Stats(NamedTuple):
    """Running mean and variance (parallel Welford update)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_stats(shape: tuple[int, ...]) -> Stats:
    """Statistics of nothing: mean 0, variance 1."""
    return Stats(jnp.zeros(shape), jnp.ones(shape), jnp.asarray(1e-4))


def update_stats(s: Stats, x: jax.Array) -> Stats:
    """Fold a batch `x` (B, ...) into `s`."""
    b_mean, b_var, n = x.mean(0), x.var(0), x.shape[0]
    delta, total = b_mean - s.mean, s.count + n
    m2 = s.var * s.count + b_var * n + delta**2 * s.count * n / total
    return Stats(s.mean + delta * n / total, m2 / total, total)


def normalize(s: Stats, x: jax.Array, clip: float) -> jax.Array:
    """(x - mean) / std, clipped."""
    return jnp.clip((x - s.mean) / jnp.sqrt(s.var + 1e-8), -clip, clip)


def gauss_logp(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log density of a diagonal Gaussian, summed over the last axis."""
    return jnp.sum(-0.5 * ((x - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


class Transition(NamedTuple):
    """One step of every env, as stored for the update."""

    done: jax.Array
    action: jax.Array
    value: jax.Array
    reward: jax.Array  # scaled, with the time-limit bootstrap added
    log_prob: jax.Array
    obs: jax.Array  # normalised
    ended: jax.Array
    success: jax.Array
    episode_return: jax.Array  # raw return of the episode that ended here (0 elsewhere)


def make_train(config: dict[str, Any]) -> Any:  # noqa: ANN401
    """`train(key) -> (runner_state, metrics)`, pure and jittable, for `config`."""
    env, env_params = functional.make(config["env_id"])
    n_envs, n_steps = config["num_envs"], config["num_steps"]
    batch = n_envs * n_steps
    num_updates = config["total_steps"] // batch
    if num_updates < 1 or batch % config["num_minibatches"]:
        raise ValueError(
            f"total_steps must be >= num_envs * num_steps = {batch} and num_minibatches must divide {batch}"
        )
    net = ActorCritic(env.action_space(env_params).shape[0], config["log_std_init"])
    tx = optax.chain(optax.clip_by_global_norm(config["max_grad_norm"]), optax.adam(config["lr"], eps=1e-5))
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    gamma = config["gamma"]

    def train(key: jax.Array) -> tuple[tuple, dict[str, jax.Array]]:
        key, k_net, k_reset = jax.random.split(key, 3)
        obs, env_state = v_reset(jax.random.split(k_reset, n_envs), env_params)
        params = net.init(k_net, obs[:1])
        opt_state = tx.init(params)
        obs_stats = update_stats(init_stats(obs.shape[1:]), obs)
        ret = jnp.zeros(n_envs)
        ep_ret = jnp.zeros(n_envs)
        runner = (params, opt_state, obs_stats, init_stats(()), ret, ep_ret, env_state, obs, key)

        def env_step(runner: tuple, _: None) -> tuple[tuple, Transition]:
            params, opt_state, obs_stats, ret_stats, ret, ep_ret, env_state, obs, key = runner
            key, k_act, k_env = jax.random.split(key, 3)
            obs_n = normalize(obs_stats, obs, config["clip_obs"])
            mean, log_std, value = net.apply(params, obs_n)
            action = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
            obs, env_state, reward, done, info = v_step(jax.random.split(k_env, n_envs), env_state, action, env_params)
            obs_stats = update_stats(obs_stats, obs)
            ret = ret * gamma + reward
            ret_stats = update_stats(ret_stats, ret)
            scaled = jnp.clip(reward / jnp.sqrt(ret_stats.var + 1e-8), -config["clip_reward"], config["clip_reward"])
            # A time limit is no failure: bootstrap from the value of the episode's last observation.
            _, _, final_value = net.apply(params, normalize(obs_stats, info["final_obs"], config["clip_obs"]))
            scaled = scaled + gamma * jnp.where(info["truncated"], final_value, 0.0)
            ep_ret = ep_ret + reward
            t = Transition(
                done, action, value, scaled, gauss_logp(action, mean, log_std), obs_n, done,
                done & info["is_success"], jnp.where(done, ep_ret, 0.0),
            )  # fmt: skip
            ret, ep_ret = jnp.where(done, 0.0, ret), jnp.where(done, 0.0, ep_ret)
            return (params, opt_state, obs_stats, ret_stats, ret, ep_ret, env_state, obs, key), t

        def gae(traj: Transition, last_value: jax.Array) -> tuple[jax.Array, jax.Array]:
            def backward(carry: tuple, t: Transition) -> tuple[tuple, jax.Array]:
                adv, next_value = carry
                not_done = 1.0 - t.done.astype(jnp.float32)
                delta = t.reward + gamma * next_value * not_done - t.value
                adv = delta + gamma * config["gae_lambda"] * not_done * adv
                return (adv, t.value), adv

            _, adv = jax.lax.scan(backward, (jnp.zeros_like(last_value), last_value), traj, reverse=True)
            return adv, adv + traj.value

        def loss_fn(params: Any, mb: tuple) -> jax.Array:  # noqa: ANN401
            traj, adv, targets = mb
            mean, log_std, value = net.apply(params, traj.obs)
            ratio = jnp.exp(gauss_logp(traj.action, mean, log_std) - traj.log_prob)
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            eps = config["clip_eps"]
            pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv).mean()
            vf = jnp.mean((value - targets) ** 2)
            entropy = jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
            return pg + config["vf_coef"] * vf - config["ent_coef"] * entropy

        def update_step(runner: tuple, i: jax.Array) -> tuple[tuple, dict[str, jax.Array]]:
            runner, traj = jax.lax.scan(env_step, runner, None, n_steps)
            params, opt_state, obs_stats, ret_stats, ret, ep_ret, env_state, obs, key = runner
            _, _, last_value = net.apply(params, normalize(obs_stats, obs, config["clip_obs"]))
            adv, targets = gae(traj, last_value)

            def epoch(carry: tuple, k: jax.Array) -> tuple[tuple, None]:
                flat = jax.tree.map(lambda x: x.reshape((batch, *x.shape[2:])), (traj, adv, targets))
                perm = jax.random.permutation(k, batch).reshape(config["num_minibatches"], -1)

                def minibatch(carry: tuple, idx: jax.Array) -> tuple[tuple, None]:
                    params, opt_state = carry
                    grads = jax.grad(loss_fn)(params, jax.tree.map(lambda x: x[idx], flat))
                    updates, opt_state = tx.update(grads, opt_state, params)
                    return (optax.apply_updates(params, updates), opt_state), None

                return jax.lax.scan(minibatch, carry, perm)[0], None

            key, k_epochs = jax.random.split(key)
            (params, opt_state), _ = jax.lax.scan(
                epoch, (params, opt_state), jax.random.split(k_epochs, config["update_epochs"])
            )
            n_ended = traj.ended.sum()
            metrics = {
                "steps": (i + 1) * batch,
                "episodes": n_ended,
                "success": traj.success.sum() / jnp.maximum(n_ended, 1),
                "return": traj.episode_return.sum() / jnp.maximum(n_ended, 1),
            }
            jax.lax.cond(
                (i + 1) % config["print_every"] == 0, lambda m: jax.debug.callback(print_progress, m), lambda m: None,
                metrics,
            )  # fmt: skip
            return (params, opt_state, obs_stats, ret_stats, ret, ep_ret, env_state, obs, key), metrics

        return jax.lax.scan(update_step, runner, jnp.arange(num_updates))

    return train


def make_evaluate(config: dict[str, Any]) -> Any:  # noqa: ANN401
    """`evaluate(key, params, obs_stats) -> (success rate, mean return)` of the deterministic policy.

    Every env runs one full episode from a fresh start; an env that crashed early counts that episode.
    """
    env, env_params = functional.make(config["env_id"])
    net = ActorCritic(env.action_space(env_params).shape[0], config["log_std_init"])
    n = config["eval_envs"]

    def evaluate(key: jax.Array, params: Any, obs_stats: Stats) -> tuple[jax.Array, jax.Array]:  # noqa: ANN401
        k_reset, k_steps = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n), env_params)

        def step(carry: tuple, k: jax.Array) -> tuple[tuple, None]:
            obs, state, running, ret, success = carry
            mean, _, _ = net.apply(params, normalize(obs_stats, obs, config["clip_obs"]))
            obs, state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k, n), state, mean, env_params
            )
            ret = ret + jnp.where(running, reward, 0.0)
            success = success | (running & done & info["is_success"])
            return (obs, state, running & ~done, ret, success), None

        init = (obs, state, jnp.ones(n, bool), jnp.zeros(n), jnp.zeros(n, bool))
        keys = jax.random.split(k_steps, env.max_episode_steps)
        (_, _, _, ret, success), _ = jax.lax.scan(step, init, keys)
        return success.mean(), ret.mean()

    return evaluate


def print_progress(m: dict[str, Any]) -> None:
    """One progress line (called from inside the jitted loop)."""
    print(
        f"steps {int(m['steps']):>9,}  episodes {int(m['episodes']):>5}  "
        f"train success {float(m['success']):.3f}  return {float(m['return']):8.2f}",
        flush=True,
    )


def main(total_steps: int = 600_000, seed: int = 0, **overrides: Any) -> dict[str, float]:
    """Train, evaluate and print the summary; returns it."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    config = CONFIG | {"total_steps": int(total_steps)} | overrides
    start = time.perf_counter()
    train = jax.jit(make_train(config))
    (params, _, obs_stats, *_), metrics = jax.block_until_ready(train(jax.random.key(seed)))
    jax.effects_barrier()  # the progress lines are printed before the summary
    train_s = time.perf_counter() - start
    success, ret = jax.jit(make_evaluate(config))(jax.random.key(seed + 1), params, obs_stats)
    steps = int(metrics["steps"][-1])
    summary = {
        "steps": steps,
        "train_seconds": train_s,
        "success_rate": float(success),
        "mean_return": float(ret),
        "first_train_return": float(metrics["return"][0]),
        "last_train_return": float(metrics["return"][-1]),
    }
    print(
        f"trained {steps:,} env steps in {train_s:.1f} s (compile included); deterministic policy over "
        f"{config['eval_envs']} episodes: success rate {summary['success_rate']:.3f}, "
        f"mean return {summary['mean_return']:.2f}",
        flush=True,
    )
    return summary


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-steps", type=int, default=600_000, help="env steps to train for")
    parser.add_argument("--seed", type=int, default=0, help="seed of the whole run")
    parser.add_argument("--num-envs", type=int, default=CONFIG["num_envs"], help="parallel envs")
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = parse_args()
    main(args.total_steps, args.seed, num_envs=args.num_envs)
