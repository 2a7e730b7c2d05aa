"""Gymnax-style functional envs: `reset(key, params)` and `step(key, state, action, params)` for one env.

    env, params = crazyflow_envs.functional.make("DroneReachPos-v0")
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)

A `FunctionalEnv` is a view of one env: every function is pure, so `jax.jit` compiles it and
`jax.vmap` over a batch of keys (and states and actions) gives a batch of envs, inside a training
loop's own `jit` or `lax.scan`. The arithmetic is that of `crazyflow_envs.core` (and
`crazyflow_envs.swarm.core` for the swarm): `make` builds the env's static configuration with the
Gymnasium env class of the id, so every keyword of that class works here too.

As in gymnax, `step` resets an env whose episode ended in the same call: it returns the first
observation of the new episode, while `info["final_obs"]` holds the last one of the old episode;
`done` is terminated or truncated (both are in `info`, so time limits can be bootstrapped). The
key passed to `step` draws the next episode's start (and any randomised parameters), so the same
keys give the same rollout.

`params` (`EnvParams`) hold what may change without recompiling: the sim data an episode starts
from (physical parameters included) and the reset ranges. They can be vmapped too, for instance to
give every env its own mass.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs import core
from crazyflow_envs.registration import ENV_IDS
from crazyflow_envs.swarm import core as swarm_core
from crazyflow_envs.swarm.batched import BatchedSwarmEnv
from sim.state import SimData
from sim.structs import pytree_dataclass

#: The swarm's id here; Gymnasium has none for it (it is a PettingZoo env, `crazyflow_envs.swarm`).
SWARM_ID = "DroneSwarm-v0"

#: Env keywords that describe a batch or an edge the functional view replaces.
_REFUSED = {
    "num_envs": "vmap reset/step over a batch of keys for a batch of envs",
    "num_worlds": "vmap reset/step over a batch of keys for a batch of worlds",
    "autoreset_mode": "step always resets an ended episode at once, as gymnax does",
    "autoreset": "step always resets an ended episode at once, as gymnax does",
    "jax_outputs": "the functional env always returns JAX arrays",
    "render_mode": "render from the state with sim.render on a Sim, or use the Gymnasium env",
    "devices": "shard the vmapped batch with jax.sharding instead",
    "step_kernel": "the XLA step is used, which jax.vmap can batch",
    "seed": "pass a key to reset",
}


@pytree_dataclass
class EnvParams:
    """What `reset` and `step` read that may change without recompiling."""

    default_sim: SimData  # one world: the state every episode starts from, physical parameters included
    options: dict[str, jax.Array]  # the task's reset ranges (swarm: formation and spacing)


class FunctionalEnv:
    """One env as pure functions (gymnax's `Environment` interface); build it with `make`.

    Attributes:
        name: the env id.
        default_params: the `EnvParams` of the keywords given to `make`.
        max_episode_steps: episode length in env steps (truncation).
        obs_slices: name -> slice of each entry of the flat observation (single-drone tasks).

    """

    def __init__(
        self, name: str, cfg: Any, default_params: EnvParams, obs_space: spaces.Space,  # noqa: ANN401
        act_space: spaces.Box, max_episode_steps: int, obs_slices: dict[str, slice] | None = None,
    ) -> None:  # fmt: skip
        self.name = name
        self.cfg = cfg
        self.default_params = default_params
        self.max_episode_steps = max_episode_steps
        self.obs_slices = obs_slices
        self._obs_space, self._act_space = obs_space, act_space

    def __repr__(self) -> str:
        return f"FunctionalEnv({self.name!r})"

    @property
    def num_actions(self) -> int:
        """Size of the action vector."""
        return int(self._act_space.shape[-1])

    def observation_space(self, params: EnvParams | None = None) -> spaces.Space:
        """Observation space of one env (a Gymnasium space; the same object each call)."""
        return self._obs_space

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        """Action space of one env: Box(-1, 1) (per drone for the swarm)."""
        return self._act_space

    def reset(self, key: jax.Array, params: EnvParams | None = None) -> tuple[Any, Any]:
        """Start an episode: `(obs, state)`; the same key gives the same start."""
        key, params = _as_key(key), self._check_params(params)
        state = self._init_state(_with_key(params.default_sim, key), params)
        state = self._reset_worlds(state, params)
        return self._first_obs(state), state

    def step(
        self,
        key: jax.Array,
        state: Any,
        action: jax.Array,
        params: EnvParams | None = None,  # noqa: ANN401
    ) -> tuple[Any, Any, jax.Array, jax.Array, dict[str, Any]]:
        """Advance one env step: `(obs, state, reward, done, info)`; an ended episode restarts at once."""
        key, params = _as_key(key), self._check_params(params)
        self._check_state(state)
        action = jnp.asarray(action)
        if action.shape != self._act_space.shape:
            raise ValueError(
                f"action must have shape {self._act_space.shape} (one env; vmap step for a batch), got {action.shape}"
            )
        if not (jnp.issubdtype(action.dtype, jnp.floating) or jnp.issubdtype(action.dtype, jnp.integer)):
            raise ValueError(f"action must be a numeric array, got dtype {action.dtype}")
        state = self._with_params(state.replace(sim=_with_key(state.sim, key)), params)
        return self._step(state, action, params)

    # Hooks of the single-drone tasks (crazyflow_envs.core); the swarm overrides them ------------

    _state_type: type = core.EnvState

    def _init_state(self, sim: SimData, params: EnvParams) -> Any:  # noqa: ANN401
        return core.init_state(self.cfg, sim, params.options)

    def _reset_worlds(self, state: Any, params: EnvParams) -> Any:  # noqa: ANN401
        return core.reset_worlds(self.cfg, state, params.default_sim, jnp.ones(1, bool))

    def _first_obs(self, state: Any) -> Any:  # noqa: ANN401
        return _first(core.observe(self.cfg, state))

    def _with_params(self, state: Any, params: EnvParams) -> Any:  # noqa: ANN401
        return state.replace(ranges=params.options)

    def _step(self, state: Any, action: jax.Array, params: EnvParams) -> tuple:  # noqa: ANN401
        state, (obs, reward, terminated, truncated, info) = core.step(self.cfg, state, params.default_sim, action[None])
        # In SameStep mode the top-level info is this step's; final_info repeats it, the masks are
        # the vector convention: neither means anything for one env.
        info = {k: v for k, v in info.items() if k not in ("final_info", "_final_info", "_final_obs")}
        info = _first(info) | {
            "terminated": terminated[0],
            "truncated": truncated[0],
            "discount": 1.0 - terminated[0].astype(reward.dtype),
        }
        return _first(obs), state, reward[0], terminated[0] | truncated[0], info

    # Argument checks ----------------------------------------------------------------------------

    def _check_params(self, params: EnvParams | None) -> EnvParams:
        if params is None:
            return self.default_params
        if not isinstance(params, EnvParams):
            raise TypeError(f"params must be the EnvParams that make() returns (or None), got {type(params).__name__}")
        return params

    def _check_state(self, state: Any) -> None:  # noqa: ANN401
        if not isinstance(state, self._state_type):
            raise TypeError(
                f"state must be the {self._state_type.__name__} that reset() or step() returns, "
                f"got {type(state).__name__}"
            )


class FunctionalSwarmEnv(FunctionalEnv):
    """The swarm as one functional env: arrays per drone, `(n_drones, ...)`.

    `obs` is (n_drones, obs_dim) and `reward` (n_drones,); `done` is the world's: every drone is
    dead or the time is up, after which the swarm restarts. A drone that crashed earlier stays dead
    until then (zero observation and reward, actions ignored); `info["terminated"]`,
    `info["truncated"]` and `info["alive"]` are per drone.
    """

    _state_type: type = swarm_core.SwarmState

    def _init_state(self, sim: SimData, params: EnvParams) -> Any:  # noqa: ANN401
        state = swarm_core.init_state(self.cfg, sim, 0, (0.0, 0.0))
        return self._with_params(state, params)

    def _reset_worlds(self, state: Any, params: EnvParams) -> Any:  # noqa: ANN401
        return swarm_core.reset_worlds(self.cfg, state, params.default_sim, jnp.ones(1, bool))

    def _first_obs(self, state: Any) -> Any:  # noqa: ANN401
        return swarm_core.observe(self.cfg, state, state.alive, state.alive)[0]

    def _with_params(self, state: Any, params: EnvParams) -> Any:  # noqa: ANN401
        return state.replace(shape_option=params.options["formation"], spacing_range=params.options["spacing"])

    def _step(self, state: Any, action: jax.Array, params: EnvParams) -> tuple:  # noqa: ANN401
        state, (obs, reward, terminated, truncated, info) = swarm_core.step(
            self.cfg, state, params.default_sim, action[None]
        )
        info = _first(info) | {"terminated": terminated[0], "truncated": truncated[0]}
        return obs[0], state, reward[0], info["world_done"], info


def make(env_id: str, **kwargs: Any) -> tuple[FunctionalEnv, EnvParams]:
    """`(env, default_params)` of a registered id (or `SWARM_ID`), with the Gymnasium env's keywords.

    Observations are flat float32 Boxes by default (`obs_mode="box"`; `obs_mode="dict"` gives the
    Dict). Batch and edge keywords (`num_envs`, `autoreset_mode`, `render_mode`, ...) are refused
    with a ValueError saying what to do instead; an unknown keyword is a TypeError.
    """
    for name in kwargs:
        if name in _REFUSED:
            raise ValueError(f"{name} cannot be set for a functional env: {_REFUSED[name]}")
    if env_id == SWARM_ID:
        return _make_swarm(kwargs)
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; expected one of {[*ENV_IDS, SWARM_ID]}")
    cls = gymnasium.envs.registration.load_env_creator(ENV_IDS[env_id])
    vec = cls(num_envs=1, autoreset_mode=core.SAME_STEP, step_kernel="xla", **({"obs_mode": "box"} | kwargs))
    params = EnvParams(default_sim=vec.sim.default_data, options=dict(vec._ranges))
    env = FunctionalEnv(
        env_id, vec.cfg, params, vec.single_observation_space, vec.single_action_space,
        vec.cfg.max_episode_steps, dict(vec.obs_slices),
    )  # fmt: skip
    vec.close()
    return env, params


def _make_swarm(kwargs: dict[str, Any]) -> tuple[FunctionalSwarmEnv, EnvParams]:
    vec = BatchedSwarmEnv(num_worlds=1, autoreset=True, step_kernel="xla", **kwargs)
    dtype = vec.sim.default_data.states.pos.dtype
    options = {
        "formation": jnp.asarray(vec._shape_option, jnp.int32),
        "spacing": jnp.asarray(vec._spacing, dtype),
    }
    params = EnvParams(default_sim=vec.sim.default_data, options=options)
    n = vec.n_drones
    obs_space = _stack_space(vec.single_observation_space, n)
    act_space = spaces.Box(-1.0, 1.0, (n, vec.single_action_space.shape[0]), np.float32)
    env = FunctionalSwarmEnv(SWARM_ID, vec.cfg, params, obs_space, act_space, vec.max_episode_steps)
    vec.close()
    return env, params


def _stack_space(space: spaces.Box, n: int) -> spaces.Box:
    """A Box of `n` copies of `space` along a new first axis."""
    return spaces.Box(np.broadcast_to(space.low, (n, *space.shape)), np.broadcast_to(space.high, (n, *space.shape)))


def _as_key(key: Any) -> jax.Array:  # noqa: ANN401
    """A typed PRNG key from `jax.random.key(...)` or a raw `jax.random.PRNGKey(...)`."""
    arr = key if isinstance(key, jax.Array) else np.asarray(key)
    if jax.dtypes.issubdtype(arr.dtype, jax.dtypes.prng_key):
        if arr.shape != ():
            raise ValueError(f"key must be one key (vmap over a batch of keys), got keys of shape {arr.shape}")
        return arr
    if arr.dtype == np.uint32 and arr.shape == (2,):
        return jax.random.wrap_key_data(arr)
    raise ValueError(
        f"key must be a JAX PRNG key (jax.random.key(seed) or jax.random.PRNGKey(seed)), got {arr.dtype} {arr.shape}"
    )


def _with_key(sim: SimData, key: jax.Array) -> SimData:
    """`sim` with `key` as its random stream."""
    return sim.replace(core=sim.core.replace(rng_key=key))


def _first(tree: Any) -> Any:  # noqa: ANN401
    """Index 0 (the one world) of every leaf."""
    return jax.tree.map(lambda x: x[0], tree)


__all__ = ["SWARM_ID", "EnvParams", "FunctionalEnv", "FunctionalSwarmEnv", "make"]
