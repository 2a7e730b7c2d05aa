"""Flax networks, running observation statistics and the checkpoint format of the JAX-native agents.

A checkpoint is a zip archive (named like the SB3 ones, `model.zip` or
`checkpoints/model_<N>_steps.zip`, so `agents.checkpoint` finds it) holding `meta.json` (the
`PolicySpec`) and `policy.msgpack` (Flax-serialised actor parameters and observation statistics).
`load_jax_policy` turns it back into a deterministic policy on flat NumPy observations. Training
checkpoints also hold `learner.npz`, every leaf of the learner state (networks, optimiser, running
statistics, the envs' state and keys), from which `train.py resume=...` continues exactly.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from crazyflow_envs import draws
from sim.structs import pytree_dataclass

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "elu": jax.nn.elu,
    "silu": jax.nn.silu,
}
CHECKPOINT_FORMAT = "crazyflow_envs.jax_policy/1"


class MLP(nn.Module):
    """Fully connected network; `init_networks` gives its parameters (orthogonal, SB3's gains)."""

    hidden: Sequence[int]
    out_size: int
    activation: str = "tanh"
    out_scale: float = 1.0  # gain of the last layer's orthogonal init; the hidden layers' is sqrt(2)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """(..., in) -> (..., out_size)."""
        act = ACTIVATIONS[self.activation]
        for n in self.hidden:
            x = act(nn.Dense(n)(x))
        return nn.Dense(self.out_size)(x)


def init_networks(key: jax.Array, nets: dict[str, MLP], in_dim: int) -> dict[str, Any]:
    """Flax parameters of each of `nets` for `in_dim` inputs: orthogonal kernels (SB3's init), zero biases.

    Each kernel is `jax.nn.initializers.orthogonal(gain)`'s construction: the QR factor of a normal
    matrix, its columns' signs fixed by R's diagonal, times sqrt(2) in hidden layers and the net's
    `out_scale` in the last. All kernels are cut from one normal draw: XLA:CPU compiles a threefry
    program per draw, so flax's per-layer init compiled in twice the time (BENCHMARKS.md
    "Thirteenth session"). The numbers depend on `key` and on the order of `nets` and their layers.
    """
    x = jnp.zeros((1, in_dim), jnp.float32)
    kernels = []  # (net name, layer name, kernel shape, gain) in draw order
    for name, net in nets.items():
        layers = jax.eval_shape(net.init, key, x)["params"]  # the layout only: traced, not run
        gains = [np.sqrt(2.0)] * len(net.hidden) + [net.out_scale]
        kernels += [(name, layer, layers[layer]["kernel"].shape, g) for layer, g in zip(layers, gains, strict=True)]
    sizes = [math.prod(shape) for _, _, shape, _ in kernels]
    normals = jnp.split(draws.normal(key, (sum(sizes),)), np.cumsum(sizes)[:-1])
    params: dict[str, Any] = {name: {"params": {}} for name in nets}
    for z, (name, layer, (n_rows, n_cols), gain) in zip(normals, kernels, strict=True):
        q, r = jnp.linalg.qr(z.reshape(max(n_rows, n_cols), min(n_rows, n_cols)))
        q = q * jnp.sign(jnp.diagonal(r))[None, :]
        kernel = jnp.asarray(gain, jnp.float32) * (q.T if n_rows < n_cols else q)
        params[name]["params"][layer] = {"kernel": kernel, "bias": jnp.zeros(n_cols, jnp.float32)}
    return params


@pytree_dataclass
class RunningStats:
    """Running mean and variance of a batch of vectors (parallel Welford update, as SB3's RunningMeanStd)."""

    mean: jax.Array  # (n,)
    var: jax.Array  # (n,)
    count: jax.Array  # () float32, samples seen (starts at a tiny epsilon)


def init_stats(size: int | tuple[int, ...]) -> RunningStats:
    """Statistics of nothing: mean 0, variance 1."""
    return RunningStats(mean=jnp.zeros(size), var=jnp.ones(size), count=jnp.asarray(1e-4, jnp.float32))


def update_stats(stats: RunningStats, x: jax.Array) -> RunningStats:
    """Fold a batch `x` (B, ...) into the statistics."""
    b_mean, b_var, b_count = jnp.mean(x, axis=0), jnp.var(x, axis=0), x.shape[0]
    delta, total = b_mean - stats.mean, stats.count + b_count
    mean = stats.mean + delta * b_count / total
    m2 = stats.var * stats.count + b_var * b_count + delta**2 * stats.count * b_count / total
    return RunningStats(mean=mean, var=m2 / total, count=total)


def normalize(stats: RunningStats, x: jax.Array, clip: float) -> jax.Array:
    """(x - mean) / std, clipped to +-clip."""
    return jnp.clip((x - stats.mean) / jnp.sqrt(stats.var + 1e-8), -clip, clip)


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """Everything needed to rebuild a policy network from its parameters.

    Attributes:
        agent: "ppo_jax" or "apg".
        obs_keys: observation dict keys in flattening order.
        obs_dim: length of the flat observation.
        net_arch: hidden layer sizes.
        activation: hidden activation name.
        squash: the action is tanh(net) (APG); otherwise the net's mean is clipped to [-1, 1] (PPO).
        norm_obs: observations are normalised with the stored running statistics.
        clip_obs: clip of normalised observations.

    """

    agent: str
    obs_keys: tuple[str, ...]
    obs_dim: int
    net_arch: tuple[int, ...]
    activation: str
    squash: bool
    norm_obs: bool
    clip_obs: float = 10.0

    def actor(self, out_scale: float = 0.01) -> MLP:
        """The actor network (4 outputs: the action mean, before squashing or clipping)."""
        return MLP(hidden=self.net_arch, out_size=4, activation=self.activation, out_scale=out_scale)


def deterministic_action(spec: PolicySpec, actor_params: Any, stats: RunningStats, obs: jax.Array) -> jax.Array:
    """Action in [-1, 1] of the deterministic policy for flat raw observations (B, obs_dim)."""
    x = normalize(stats, obs, spec.clip_obs) if spec.norm_obs else obs
    mean = spec.actor().apply(actor_params, x)
    return jnp.tanh(mean) if spec.squash else jnp.clip(mean, -1.0, 1.0)


def save_policy(
    path: Path, spec: PolicySpec, actor_params: Any, stats: RunningStats, extra: dict | None = None,
    learner_state: Any = None,
) -> None:  # fmt: skip
    """Write a checkpoint zip (see the module docstring); `extra` goes into meta.json."""
    meta = dataclasses.asdict(spec) | {"format": CHECKPOINT_FORMAT} | (extra or {})
    state = {"actor": jax.device_get(actor_params), "obs_stats": jax.device_get(dataclasses.asdict(stats))}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w") as zf:
        zf.writestr("meta.json", json.dumps(meta, indent=1))
        zf.writestr("policy.msgpack", flax.serialization.msgpack_serialize(state))
        if learner_state is not None:
            zf.writestr("learner.npz", _leaves_to_npz(learner_state))
    tmp.replace(path)


def _is_key(x: Any) -> bool:  # noqa: ANN401
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _leaves_to_npz(tree: Any) -> bytes:  # noqa: ANN401
    """Every leaf of `tree` as NumPy (typed PRNG keys as their raw key data), in leaf order."""
    leaves = [jax.random.key_data(x) if _is_key(x) else x for x in jax.tree.leaves(tree)]
    buf = io.BytesIO()
    np.savez(buf, *[np.asarray(jax.device_get(x)) for x in leaves])
    return buf.getvalue()


def load_learner_state(path: str | Path, like: Any) -> Any:  # noqa: ANN401
    """The learner state saved in a training checkpoint, shaped and placed like `like` (a fresh state).

    Raises ValueError if the checkpoint holds no learner state (a policy-only file) or one of
    another configuration (other networks, batch size or env).
    """
    try:
        with zipfile.ZipFile(path) as zf:
            if "learner.npz" not in zf.namelist():
                raise ValueError(f"checkpoint {str(path)!r} holds a policy only, no learner state to resume from")
            with np.load(io.BytesIO(zf.read("learner.npz"))) as npz:
                saved = [npz[f"arr_{i}"] for i in range(len(npz.files))]
    except ValueError:
        raise
    except Exception as e:  # a truncated or foreign file raises any of several errors
        raise ValueError(f"checkpoint {str(path)!r} could not be loaded ({type(e).__name__}: {e})") from None
    leaves, treedef = jax.tree.flatten(like)
    if len(saved) != len(leaves):
        raise ValueError(
            f"checkpoint {str(path)!r} is of another configuration ({len(saved)} arrays, expected {len(leaves)})"
        )
    out = []
    for i, (old, new) in enumerate(zip(saved, leaves, strict=True)):
        raw = jax.random.key_data(new) if _is_key(new) else new
        if old.shape != raw.shape or old.dtype != raw.dtype:
            raise ValueError(
                f"checkpoint {str(path)!r} is of another configuration (array {i}: {old.dtype}{list(old.shape)}, "
                f"expected {raw.dtype}{list(raw.shape)})"
            )
        arr = jax.device_put(old, raw.sharding)
        out.append(jax.random.wrap_key_data(arr, impl=jax.random.key_impl(new)) if _is_key(new) else arr)
    return jax.tree.unflatten(treedef, out)


def read_policy(path: str | Path) -> tuple[PolicySpec, Any, RunningStats, dict[str, Any]]:
    """(spec, actor params, observation statistics, meta) of a checkpoint zip; ValueError if unreadable."""
    try:
        with zipfile.ZipFile(path) as zf:
            meta = json.loads(zf.read("meta.json"))
            state = flax.serialization.msgpack_restore(zf.read("policy.msgpack"))
    except Exception as e:  # a truncated or foreign file raises any of several errors
        raise ValueError(f"checkpoint {str(path)!r} could not be loaded ({type(e).__name__}: {e})") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"checkpoint {str(path)!r} could not be loaded (format {meta.get('format')!r} is not a JAX policy)"
        )
    fields = {f.name for f in dataclasses.fields(PolicySpec)}
    kwargs = {k: v for k, v in meta.items() if k in fields}
    spec = PolicySpec(**kwargs | {"obs_keys": tuple(kwargs["obs_keys"]), "net_arch": tuple(kwargs["net_arch"])})
    stats = RunningStats(**{k: jnp.asarray(v) for k, v in state["obs_stats"].items()})
    actor = jax.tree.map(jnp.asarray, state["actor"])
    return spec, actor, stats, meta


# Module level, spec static: every policy of one spec shares one compiled function.
_jit_action = jax.jit(deterministic_action, static_argnums=0)


def make_numpy_policy(spec: PolicySpec, actor_params: Any, stats: RunningStats) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic policy on flat NumPy observation batches (n, obs_dim) -> (n, 4) float32."""

    def policy(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if obs.ndim != 2 or obs.shape[1] != spec.obs_dim:
            raise ValueError(f"observations must have shape (n, {spec.obs_dim}), got {obs.shape}")
        return np.asarray(_jit_action(spec, actor_params, stats, jnp.asarray(obs)), np.float32)

    return policy


def load_jax_policy(checkpoint_path: str | Path) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic policy stored in a JAX-agent checkpoint, on flat NumPy observations."""
    spec, actor, stats, _ = read_policy(checkpoint_path)
    return make_numpy_policy(spec, actor, stats)
