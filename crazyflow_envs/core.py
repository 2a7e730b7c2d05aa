"""The env as pure functions over an `EnvState` pytree: reset, step with autoreset, observe.

`DroneVecEnv` (base.py) wraps these for Gymnasium; the JAX-native trainer calls them directly
inside its own jitted loop. All functions take a hashable `EnvConfig` as their first argument,
which `jax.jit` treats as static.

The first part is the core every env shares, the single-drone tasks and the swarm
(`crazyflow_envs/swarm/core.py`): `DroneConfig`, the sim restart of reset worlds, the action
sanitising, the physics step, the reward weighting and the compiled (packed) step and reset. The
rest is the single-drone env on top of it.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs.actions import ACTION_SIZE, ActionScale, action_to_command
from crazyflow_envs.tasks.task import Ranges, Task, TaskState, base_obs_space, is_finite
from sim import Control, Dynamics, packed_step, packing
from sim.packed_step import PackedSpec
from sim.state import SimData, stage_command
from sim.structs import changed_leaves, pytree_dataclass

NEXT_STEP, SAME_STEP = "NextStep", "SameStep"  # anything else: autoreset disabled


@dataclasses.dataclass(frozen=True)
class DroneConfig:
    """Static settings every env shares, single drone and swarm (hashable: envs of one configuration share code)."""

    control: Control
    dynamics: Dynamics
    n_substeps: int  # sim steps per env step
    max_episode_steps: int
    action_scale: ActionScale
    weights: tuple[tuple[str, float], ...]  # reward-term weights
    sim_step: Callable[[SimData, int], SimData]
    sim_reset: Callable[[SimData, SimData, jax.Array], SimData]
    #: The step info's keys besides the reward terms' `reward_<term>` (each env kind names its own).
    info_keys: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        check_reward_terms([k for k, _ in self.weights], self.info_keys)


def select(mask: jax.Array, new: Any, old: Any) -> Any:  # noqa: ANN401
    """Select `new` where `mask` (broadcast over trailing axes), over pytrees of arrays."""
    return jax.tree.map(lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - mask.ndim)), n, o), new, old)


def restart_sim(cfg: DroneConfig, sim: SimData, default_sim: SimData, mask: jax.Array) -> tuple[SimData, jax.Array]:
    """The masked (W,) worlds back to their defaults, and a fresh key to draw their new episodes."""
    sim = cfg.sim_reset(sim, default_sim, mask)
    key, sub = jax.random.split(sim.core.rng_key)
    return sim.replace(core=sim.core.replace(rng_key=key)), sub


def sanitize_action(action: jax.Array, live: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Clip to [-1, 1]; a drone's action with a non-finite entry, or of a drone not `live`, becomes 0 (hover).

    Returns (action, bool per drone: the (live) drone's action had a non-finite entry).
    """
    bad = jnp.any(~jnp.isfinite(action), axis=-1)
    if live is None:
        return jnp.clip(jnp.where(bad[..., None], 0.0, action), -1.0, 1.0), bad
    return jnp.clip(jnp.where((bad | ~live)[..., None], 0.0, action), -1.0, 1.0), bad & live


def advance(cfg: DroneConfig, sim: SimData, action: jax.Array) -> SimData:
    """Apply `action` (W, D, 4) and advance the sim by one env step (`n_substeps` sim steps)."""
    cmd = action_to_command(action, sim, cfg.control, cfg.dynamics, cfg.action_scale)
    return cfg.sim_step(stage_command(sim, cmd, cfg.control), cfg.n_substeps)


def weighted_reward(cfg: DroneConfig, terms: dict[str, jax.Array]) -> jax.Array:
    """The reward: the terms weighted by `cfg.weights` (a term without a weight counts 0)."""
    weights = dict(cfg.weights)
    return sum(weights.get(k, 0.0) * v for k, v in terms.items())


#: Each reward term is the flat info key `reward_<term>`, as Gymnasium's MuJoCo v5 envs report
#: `reward_forward`, `reward_ctrl`: flat keys, which every vector-env reader handles (torchrl's
#: reader fails on a nested info dict, docs/rl-libraries.md "torchrl").
REWARD_KEY_PREFIX = "reward_"


def reward_info(terms: dict[str, Any]) -> dict[str, Any]:
    """The info entries of the reward terms {term: value}: {`reward_<term>`: value}."""
    return {REWARD_KEY_PREFIX + k: v for k, v in terms.items()}


def reward_terms_of(info: dict[str, Any]) -> dict[str, Any]:
    """The reward terms {term: value} of a step info (one level: masks and other keys are left out)."""
    n = len(REWARD_KEY_PREFIX)
    return {k[n:]: v for k, v in info.items() if k.startswith(REWARD_KEY_PREFIX)}


def check_reward_terms(names: Iterable[Any], info_keys: Iterable[str]) -> None:
    """ValueError unless every term name is a non-empty string whose `reward_<term>` is no other info key."""
    taken = set(info_keys)
    for name in names:
        if not isinstance(name, str) or not name:
            raise ValueError(f"reward term names must be non-empty strings, got {name!r}")
        key = REWARD_KEY_PREFIX + name
        if key in taken or f"_{key}" in taken:
            raise ValueError(f"reward term {name!r}: its info key {key!r} is already an info key of this env")


StepFn = Callable[[Any, Any, SimData, jax.Array], tuple[Any, tuple]]  # (cfg, state, default_sim, action)


@functools.cache
def compiled_step(step_fn: StepFn, cfg: DroneConfig) -> Callable:
    """Jitted `(state, default_sim, action) -> (state, outputs)` of `step_fn` for `cfg` (cached)."""
    return jax.jit(functools.partial(step_fn, cfg))


@functools.cache
def compiled_reset(reset_fn: Callable, observe_fn: Callable, cfg: DroneConfig) -> Callable:
    """Jitted `(state, default_sim, mask) -> (state, obs)`: `reset_fn` in the masked worlds, then `observe_fn`."""

    def reset(state: Any, default_sim: SimData, mask: jax.Array | None) -> tuple[Any, Any]:  # noqa: ANN401
        state = reset_fn(cfg, state, default_sim, mask)
        return state, observe_fn(cfg, state)

    return jax.jit(reset)


def state_spec(step_fn: StepFn, cfg: DroneConfig, state: Any, default_sim: SimData, action: Any) -> PackedSpec:  # noqa: ANN401
    """Which leaves of `state` a step changes: those travel packed between packed steps (traced once)."""
    changed = changed_leaves(lambda s, _: step_fn(cfg, s, default_sim, jnp.asarray(action))[0], state, 1)
    return packed_step.spec_of(state, changed, [False] * len(changed), state.steps.shape[0])


def constant_spec(tree: Any, n_worlds: int) -> PackedSpec:  # noqa: ANN401
    """A spec that packs every leaf of `tree` with the world axis (for inputs such as the default sim)."""
    every = [True] * len(jax.tree.leaves(tree))
    return packed_step.spec_of(tree, every, every, n_worlds)


@functools.cache
def compiled_packed_step(step_fn: StepFn, cfg: DroneConfig) -> Callable:
    """`step_fn` for `cfg` on packed state (`sim.packed_step.PackedCarry`), with packed outputs.

    Returns `(parts, default_parts, action, *, spec, default_spec) -> ((buffers, loose), out_buffers,
    layout)`: the state and the default sim as a carry's parts, the new state's buffers and loose
    leaves, and the outputs packed into one buffer per dtype; `sim.packing.unpack(layout,
    jax.device_get(out_buffers))` gives them as NumPy. At 1024 envs on the 2-core CPU the call
    otherwise took 81 arrays in and 48 out, about 1.7 us each, and the per-leaf selects of the
    autoreset ran as separate kernels; packed, they fuse into the packing (BENCHMARKS.md, "Env step").
    """
    layouts: dict[tuple, packing.Layout] = {}  # filled while tracing, per action shape

    def packed(state: Any, default_parts: tuple, action: Any, default_spec: PackedSpec) -> tuple[Any, tuple]:  # noqa: ANN401
        new, out = step_fn(cfg, state, default_spec.unpacked(default_parts), jnp.asarray(action))
        layout = layouts[action.shape] = packing.layout_of(out, action.shape[0])
        return new, packing.pack(layout, out)

    run = packed_step.packed_jit(packed, ("default_spec",))

    def call(parts: tuple, default_parts: tuple, action: Any, spec: PackedSpec, default_spec: PackedSpec) -> tuple:  # noqa: ANN401
        new_parts, out = run(parts, default_parts, action, spec=spec, default_spec=default_spec)
        return new_parts, out, layouts[action.shape]

    return call


# The single-drone env ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EnvConfig(DroneConfig):
    """Static settings of a single-drone env (one drone per world, a `Task`)."""

    task: Task
    autoreset_mode: str
    info_keys: ClassVar[tuple[str, ...]] = (
        "is_success", "crashed", "diverged", "action_nonfinite", "final_obs", "final_info"
    )  # fmt: skip
    # Resample only the few reset worlds (`_sample_episodes`); off for envs split over several
    # devices, where counting the reset worlds would be an all-reduce in every step (`sim.stages.SHARDED`).
    compact_reset: bool = True
    obs_mode: str = "dict"  # "box": the Dict's entries concatenated in its (sorted) key order


@pytree_dataclass
class EnvState:
    """Everything that changes while an env runs."""

    sim: SimData
    task: TaskState
    ranges: Ranges  # randomisation ranges, arrays so that new ranges do not recompile
    steps: jax.Array  # (W,) int32 env steps since the last reset
    prev_action: jax.Array  # (W, 4) action of the previous step, zeros after reset
    done: jax.Array  # (W,) bool, episode ended at the last step (NEXT_STEP resets it at the next)


def observe(cfg: EnvConfig, state: EnvState) -> dict[str, jax.Array]:
    """Observation dict of every world, float32."""
    s = state.sim.states
    obs = {"pos": s.pos[:, 0], "quat": s.quat[:, 0], "vel": s.vel[:, 0], "ang_vel": s.ang_vel[:, 0]}
    obs |= cfg.task.observe(state.sim, state.task, state.steps)
    limits = base_obs_space() | cfg.task.extra_obs_space()
    obs = {k: jnp.clip(v, limits[k].low, limits[k].high).astype(jnp.float32) for k, v in obs.items()}
    if cfg.obs_mode == "box":
        return jnp.concatenate([obs[k] for k in sorted(obs)], axis=-1)
    return obs


def obs_slices(space: spaces.Dict) -> dict[str, slice]:
    """Name -> slice of each entry of a Dict observation space in its flat (obs_mode="box") form."""
    out, start = {}, 0
    for name, sub in space.spaces.items():  # a Dict keeps its keys sorted, as `observe` concatenates them
        out[name] = slice(start, start + int(np.prod(sub.shape)))
        start = out[name].stop
    return out


#: Batches from this many worlds up sample new episodes for a few worlds only when few reset
#: (`_sample_episodes`); below it sampling every world is as cheap.
COMPACT_RESET_MIN_WORLDS = 256


def _sample_episodes(
    cfg: EnvConfig, key: jax.Array, sim: SimData, task: TaskState, ranges: Ranges, mask: jax.Array | None
) -> tuple[Any, TaskState]:
    """(states, task state) with a new episode in the masked worlds (None: every world), the rest as they were.

    An autoreset runs at every env step and usually resets a few worlds, while sampling draws
    random numbers for every world it is given (about a third of a 1024-env step on the 2-core
    CPU, BENCHMARKS.md "Env step"). So with up to `n // 16` masked worlds, only those are
    gathered, sampled and scattered back; with more, every world is sampled and the masked kept.
    """
    if mask is None:  # a reset of every world (the env's `reset()`): one sampler in the program, nothing to keep
        new_sim, new_task = cfg.task.reset(key, sim, task, ranges)
        return new_sim.states, new_task
    n = mask.shape[0]

    def every_world(_: None) -> tuple[Any, TaskState]:
        new_sim, new_task = cfg.task.reset(key, sim, task, ranges)
        return select(mask, new_sim.states, sim.states), select(mask, new_task, task)

    if n < COMPACT_RESET_MIN_WORLDS or not cfg.compact_reset:
        return every_world(None)
    room = n // 16

    def few_worlds(_: None) -> tuple[Any, TaskState]:
        idx = jnp.nonzero(mask, size=room, fill_value=n)[0]  # padding points past the end: dropped below
        take = jnp.minimum(idx, n - 1)
        picked = jax.tree.map(lambda x: x[take] if x.ndim and x.shape[0] == n else x, (sim, task))
        new_sim, new_task = cfg.task.reset(key, *picked, ranges)  # unused gathers are compiled away

        def put(old: jax.Array, new: jax.Array) -> jax.Array:
            return old.at[idx].set(new, mode="drop")

        return jax.tree.map(put, sim.states, new_sim.states), jax.tree.map(put, task, new_task)

    return jax.lax.cond(jnp.sum(mask) <= room, few_worlds, every_world, None)


def reset_worlds(cfg: EnvConfig, state: EnvState, default_sim: SimData, mask: jax.Array | None) -> EnvState:
    """Start a new episode in the masked worlds, every other left exactly as it was; `mask=None`: in every world.

    None compiles a smaller program than an all-True mask (no choice between samplers) and gives
    the same state.
    """
    every = mask is None
    mask = jnp.ones(state.steps.shape[0], bool) if every else mask
    sim, sub = restart_sim(cfg, state.sim, default_sim, mask)
    states, task = _sample_episodes(cfg, sub, sim, state.task, state.ranges, None if every else mask)
    return state.replace(
        sim=sim.replace(states=states),
        task=task,
        steps=jnp.where(mask, 0, state.steps),
        prev_action=jnp.where(mask[:, None], 0.0, state.prev_action),
        done=jnp.where(mask, False, state.done),
    )


def physics_step(cfg: EnvConfig, state: EnvState, action: jax.Array) -> EnvState:
    """Apply `action` (W, 4) and advance the sim by one env step (n_substeps sim steps)."""
    sim = advance(cfg, state.sim, action[:, None, :])
    return state.replace(sim=sim, steps=state.steps + 1, prev_action=action)


def evaluate(cfg: EnvConfig, prev: EnvState, state: EnvState, action: jax.Array) -> tuple[EnvState, dict[str, Any]]:
    """Termination, truncation, reward terms and success of a stepped state."""
    task = cfg.task.update(state.sim, state.task, state.steps)
    state = state.replace(task=task)
    crash = cfg.task.crashed(prev.sim, state.sim, task)
    finished = cfg.task.finished(state.sim, task)
    terminated = crash | finished
    truncated = (state.steps >= cfg.max_episode_steps) & ~terminated
    diverged = ~is_finite(state.sim)
    terms = cfg.task.reward_terms(prev.sim, state.sim, task, action, prev.prev_action, crash)
    # A diverged world's terms are NaN; it gets the crash penalty only.
    terms = {k: jnp.where(diverged, v if k == "crash" else 0.0, v) for k, v in terms.items()}
    reward = weighted_reward(cfg, terms)
    success = cfg.task.success(state.sim, task, state.steps, terminated | truncated)
    info = {"is_success": success, "crashed": crash, "diverged": diverged} | reward_info(terms)
    return state, {"terminated": terminated, "truncated": truncated, "reward": reward, "info": info}


def step(cfg: EnvConfig, state: EnvState, default_sim: SimData, action: jax.Array) -> tuple[EnvState, tuple]:
    """One env step with the configured autoreset; returns (state, (obs, reward, term, trunc, info)).

    NEXT_STEP: worlds that ended at the previous step are reset instead of stepped; they return
    the reset observation, reward 0 and no termination. SAME_STEP: worlds that end now are reset
    at once; their last observation and info are returned under `final_obs` / `final_info`.
    Rewards are always computed on the stepped state, never on a freshly reset one.
    """
    action, nonfinite = sanitize_action(action.astype(state.prev_action.dtype))
    stepped, out = evaluate(cfg, state, physics_step(cfg, state, action), action)
    info = out["info"] | {"action_nonfinite": nonfinite}
    ended = out["terminated"] | out["truncated"]
    # A world that diverged carries NaNs in its sim state: reset it in every mode so it can never
    # leak into observations or the next update.
    if cfg.autoreset_mode == NEXT_STEP:
        was_done = state.done
        new = reset_worlds(cfg, stepped, default_sim, was_done | info["diverged"])
        new = new.replace(done=ended & ~was_done)
        reward = jnp.where(was_done, 0.0, out["reward"])
        terminated, truncated = out["terminated"] & ~was_done, out["truncated"] & ~was_done
        info = jax.tree.map(
            lambda x: jnp.where(was_done.reshape((-1,) + (1,) * (x.ndim - 1)), jnp.zeros_like(x), x), info
        )
        return new, (observe(cfg, new), reward, terminated, truncated, info)
    if cfg.autoreset_mode == SAME_STEP:
        final_obs = jax.tree.map(jnp.nan_to_num, observe(cfg, stepped))
        new = reset_worlds(cfg, stepped, default_sim, ended | info["diverged"])
        info = info | {"final_obs": final_obs, "_final_obs": ended, "final_info": dict(info), "_final_info": ended}
        return new, (observe(cfg, new), out["reward"], out["terminated"], out["truncated"], info)
    new = reset_worlds(cfg, stepped, default_sim, info["diverged"])
    new = new.replace(done=ended)
    return new, (observe(cfg, new), out["reward"], out["terminated"], out["truncated"], info)


def info_mask(cfg: EnvConfig, state: EnvState, out: tuple) -> jax.Array:
    """(W,) bool: the worlds whose top-level `info` is this step's, as Gymnasium's `_key` masks say.

    As in `gymnasium.vector.SyncVectorEnv`: a NEXT_STEP world that was reset instead of stepped has
    no step info, and a SAME_STEP world that just ended has its step info under `final_info`.
    """
    if cfg.autoreset_mode == NEXT_STEP:
        return ~state.done
    if cfg.autoreset_mode == SAME_STEP:
        return ~(out[2] | out[3])
    return jnp.ones_like(state.done)


def masked_step(cfg: EnvConfig, state: EnvState, default_sim: SimData, action: jax.Array) -> tuple[EnvState, tuple]:
    """`step`, with `info_mask` appended to its outputs (what the Gymnasium edge needs)."""
    new, out = step(cfg, state, default_sim, action)
    return new, (*out, info_mask(cfg, state, out))


@functools.partial(jax.jit, static_argnums=0)
def init_state(cfg: EnvConfig, sim: SimData, ranges: Ranges) -> EnvState:
    """Env state of a fresh sim before the first reset.

    Jitted, so that it is one program: built eagerly, each of its zeros compiled a small program of
    its own (about 0.4 s on a GPU).
    """
    w = sim.core.n_worlds
    return EnvState(
        sim=sim,
        task=cfg.task.init_state(w),
        ranges=ranges,
        steps=jnp.zeros(w, jnp.int32),
        prev_action=jnp.zeros((w, ACTION_SIZE), sim.states.pos.dtype),
        done=jnp.zeros(w, bool),
    )
