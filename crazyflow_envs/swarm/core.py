"""The swarm task as pure functions over a `SwarmState` pytree, batched over (worlds, drones).

Every function takes a hashable `SwarmConfig` first (static under `jax.jit`). One env step is one
jitted call for all worlds and drones: actions to commands, sim substeps, pairwise contacts,
rewards, termination, observations and (optionally) the same-step reset of finished worlds.

Drone-drone distances are computed for all pairs, O(D^2) time and memory per world: fine up to a
few hundred drones per world. Beyond that the pair matrix dominates, and a uniform grid (cell =
neighbour range) with a fixed number of candidates per cell would replace `pair_distances` and
`top_k` here and in `sim.collision`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from crazyflow_envs.actions import ACTION_SIZE
from crazyflow_envs.core import (
    DroneConfig,
    advance,
    restart_sim,
    reward_info,
    sanitize_action,
    select,
    weighted_reward,
)
from crazyflow_envs.swarm.formation import assign_slots, draw_slots
from crazyflow_envs.swarm.observe import observe
from crazyflow_envs.tasks.task import finite_drones
from sim.collision import floor_contact, pair_distances, sphere_centers
from sim.rotation import quat_to_matrix
from sim.state import SimData
from sim.structs import pytree_dataclass

#: Reward-term weights; override any of them with `reward_weights`.
DEFAULT_WEIGHTS = {
    "progress": 5.0,  # decrease of the slot distance this step [m]
    "slot_error": -0.1,  # slot distance [m]
    "alive": 0.2,  # 1 per step in the episode: with it, crashing early never pays
    "precision": 1.0,  # exp(-(d / success_radius)^2)
    "collision": -20.0,  # 1 at the step the drone crashes (drone, floor, flip, lost, diverged)
    "near_miss": -1.0,  # sum over live neighbours of the intrusion into near_miss_dist, in [0, 1] each
    "action_smoothness": -0.05,  # |a - a_prev|^2
}


@dataclasses.dataclass(frozen=True)
class SwarmConfig(DroneConfig):
    """Static settings of a swarm env: `DroneConfig`'s and the formation task's."""

    info_keys: ClassVar[tuple[str, ...]] = (
        "is_success", "collision_drone", "collision_floor", "was_alive", "alive", "world_done",
        "action_nonfinite", "final_obs",
    )  # fmt: skip

    n_drones: int
    n_neighbors: int  # K nearest neighbours in each observation
    collision_radius: float  # collision-sphere radius [m]
    sphere_center: tuple[float, float, float]  # collision-sphere centre, body frame [m]
    floor_z: float  # floor height [m]
    near_miss_dist: float  # sphere-centre distance below which near_miss grows [m]
    neighbor_range: float  # neighbours farther than this are masked out [m]
    success_radius: float  # slot distance counted as "in the slot" [m]
    success_speed: float  # speed below which a drone in its slot holds it [m/s]
    hold_steps: int  # steps the whole formation must be held for success
    max_slot_error: float  # a drone this much farther from its slot than at the start is lost (terminated) [m]
    max_tilt: float  # tilt beyond which a drone has flipped (terminated) [rad]
    start_height: tuple[float, float]  # start altitude range [m]
    start_jitter: float  # start xy jitter around the 1 m start grid [m]
    start_speed: tuple[float, float]  # start velocity range, per horizontal and vertical axis +- [m/s]
    formation_height: tuple[float, float]  # formation altitude range [m]
    formation_center: float  # half-extent of the formation centre's xy box [m]
    global_obs: bool  # add communication-free global features to the observations
    autoreset: bool  # reset finished worlds in the same step (batched training form)


@pytree_dataclass
class SwarmState:
    """Everything that changes while a swarm env runs."""

    sim: SimData
    slots: jax.Array  # (W, D, 3) each drone's formation slot, world frame [m]
    start_error: jax.Array  # (W, D) slot distance at the episode's start [m]
    shape: jax.Array  # (W,) int32 formation shape id of the episode (formation.SHAPES)
    spacing: jax.Array  # (W,) slot spacing of the episode [m]
    alive: jax.Array  # (W, D) bool, still in the episode
    steps: jax.Array  # (W,) int32 env steps since the last reset
    prev_action: jax.Array  # (W, D, 4) last action, zeros after reset
    hold: jax.Array  # (W,) int32 consecutive steps the whole formation was held
    done: jax.Array  # (W,) bool, the world's episode has ended (no autoreset)
    shape_option: jax.Array  # () int32 formation of the next episodes, -1 = random
    spacing_range: jax.Array  # (2,) spacing range of the next episodes [m]


def init_state(cfg: SwarmConfig, sim: SimData, shape_option: int, spacing_range: tuple[float, float]) -> SwarmState:
    """State of a fresh sim before the first reset (every world ended, so every world resets)."""
    w, d, dt = sim.core.n_worlds, cfg.n_drones, sim.states.pos.dtype
    return SwarmState(
        sim=sim,
        slots=jnp.zeros((w, d, 3), dt),
        start_error=jnp.zeros((w, d), dt),
        shape=jnp.zeros(w, jnp.int32),
        spacing=jnp.zeros(w, dt),
        alive=jnp.zeros((w, d), bool),
        steps=jnp.zeros(w, jnp.int32),
        prev_action=jnp.zeros((w, d, ACTION_SIZE), dt),
        hold=jnp.zeros(w, jnp.int32),
        done=jnp.ones(w, bool),
        shape_option=jnp.asarray(shape_option, jnp.int32),
        spacing_range=jnp.asarray(spacing_range, dt),
    )


def _draw_episode(cfg: SwarmConfig, key: jax.Array, state: SwarmState, sim: SimData) -> tuple[SimData, dict]:
    """Draw start states and formations for every world (the caller keeps the masked ones)."""
    w, d, dt = state.alive.shape[0], cfg.n_drones, sim.states.pos.dtype
    k_xy, k_z, k_vel, k_slots = jax.random.split(key, 4)
    grid = sim.states.pos  # the sim's default start grid, 1 m apart
    jitter = jax.random.uniform(k_xy, (w, d, 2), dt, -cfg.start_jitter, cfg.start_jitter)
    z = jax.random.uniform(k_z, (w, d, 1), dt, *cfg.start_height)
    pos = jnp.concatenate([grid[..., :2] + jitter, z], -1)
    top = jnp.asarray([cfg.start_speed[0], cfg.start_speed[0], cfg.start_speed[1]], dt)
    vel = jax.random.uniform(k_vel, (w, d, 3), dt, -top, top)
    slots, shape, spacing = draw_slots(
        k_slots, w, d, state.shape_option, state.spacing_range, cfg.formation_center, cfg.formation_height, dt
    )
    slots = assign_slots(pos, slots)
    return sim.replace(states=sim.states.replace(pos=pos, vel=vel)), {
        "slots": slots,
        "shape": shape,
        "spacing": spacing,
    }


def reset_worlds(cfg: SwarmConfig, state: SwarmState, default_sim: SimData, mask: jax.Array) -> SwarmState:
    """Start a new episode in the masked (W,) worlds; every other world is left exactly as it was."""
    sim, sub = restart_sim(cfg, state.sim, default_sim, mask)
    # The greedy slot assignment is D sequential steps: skip it on steps where no world resets.
    new_sim, episode = jax.lax.cond(
        jnp.any(mask), lambda: _draw_episode(cfg, sub, state, sim),
        lambda: (sim, {"slots": state.slots, "shape": state.shape, "spacing": state.spacing}),
    )  # fmt: skip
    slots = select(mask, episode["slots"], state.slots)
    states = select(mask, new_sim.states, sim.states)
    return state.replace(
        sim=sim.replace(states=states),
        slots=slots,
        start_error=select(mask, jnp.linalg.norm(slots - states.pos, axis=-1), state.start_error),
        shape=jnp.where(mask, episode["shape"], state.shape),
        spacing=jnp.where(mask, episode["spacing"], state.spacing),
        alive=state.alive | mask[:, None],
        steps=jnp.where(mask, 0, state.steps),
        prev_action=select(mask, jnp.zeros_like(state.prev_action), state.prev_action),
        hold=jnp.where(mask, 0, state.hold),
        done=state.done & ~mask,
    )


def contacts(cfg: SwarmConfig, sim: SimData, alive: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Drone-drone contact among live drones, floor contact (both (W, D) bool), and (W, D, D) distances.

    Same sphere test as `Sim.contacts("drones")`; dead drones are out of the world and touch nothing.
    """
    s = sim.states
    centers = sphere_centers(s.pos, s.quat, jnp.asarray(cfg.sphere_center, s.pos.dtype))
    pair = alive[:, :, None] & alive[:, None, :]
    dist = jnp.where(pair, pair_distances(centers), jnp.inf)
    drone = jnp.any(dist < 2 * cfg.collision_radius, axis=-1) & alive
    return drone, floor_contact(centers, cfg.collision_radius, cfg.floor_z) & alive, dist


def reward_terms(
    cfg: SwarmConfig, prev: SwarmState, sim: SimData, action: jax.Array, crash: jax.Array, dist: jax.Array
) -> dict[str, jax.Array]:
    """Named (W, D) reward terms before weighting; see `DEFAULT_WEIGHTS`."""
    err = jnp.linalg.norm(prev.slots - sim.states.pos, axis=-1)
    prev_err = jnp.linalg.norm(prev.slots - prev.sim.states.pos, axis=-1)
    contact = 2 * cfg.collision_radius
    intrusion = jnp.clip((cfg.near_miss_dist - dist) / (cfg.near_miss_dist - contact), 0.0, 1.0)
    return {
        "progress": prev_err - err,
        "slot_error": err,
        "precision": jnp.exp(-((err / cfg.success_radius) ** 2)),
        "alive": jnp.ones_like(err),
        "collision": crash.astype(err.dtype),
        "near_miss": jnp.sum(intrusion, axis=-1),
        "action_smoothness": jnp.sum((action - prev.prev_action) ** 2, axis=-1),
    }


def evaluate(cfg: SwarmConfig, prev: SwarmState, sim: SimData, action: jax.Array) -> tuple[SwarmState, dict]:
    """Termination, truncation, rewards and success of a stepped sim; returns the new state and outputs."""
    was_alive = prev.alive
    finite = finite_drones(sim)
    # Dead drones are frozen where they stopped; a drone that diverges now keeps its last finite state.
    sim = sim.replace(states=select(was_alive & finite, sim.states, prev.sim.states))
    hit_drone, hit_floor, dist = contacts(cfg, sim, was_alive)
    pos, vel = sim.states.pos, sim.states.vel
    err = jnp.linalg.norm(prev.slots - pos, axis=-1)
    flipped = quat_to_matrix(sim.states.quat)[..., 2, 2] < jnp.cos(cfg.max_tilt)
    lost = err > prev.start_error + cfg.max_slot_error
    crash = was_alive & (hit_drone | hit_floor | flipped | lost | ~finite)
    alive = was_alive & ~crash
    steps = prev.steps + 1
    time_up = steps >= cfg.max_episode_steps
    in_slot = (err < cfg.success_radius) & (jnp.linalg.norm(vel, axis=-1) < cfg.success_speed)
    hold = jnp.where(jnp.all(alive & in_slot, axis=-1), prev.hold + 1, 0)
    terms = reward_terms(cfg, prev, sim, action, crash, dist)
    terms = {k: jnp.where(was_alive, jnp.where(jnp.isfinite(v), v, 0.0), 0.0) for k, v in terms.items()}
    reward = weighted_reward(cfg, terms)
    ended = time_up | ~jnp.any(alive, axis=-1)
    state = prev.replace(sim=sim, alive=alive, steps=steps, prev_action=action, hold=hold, done=prev.done | ended)
    info = {
        "is_success": hold >= cfg.hold_steps,
        "collision_drone": hit_drone & was_alive,
        "collision_floor": hit_floor & was_alive,
        "was_alive": was_alive,
        "alive": alive,
        "world_done": ended,
    } | reward_info(terms)
    out = {"reward": reward, "terminated": crash, "truncated": alive & time_up[:, None], "info": info}
    return state, out


def observe_state(cfg: SwarmConfig, state: SwarmState) -> jax.Array:
    """(W, D, obs) observations of the live drones of `state` (what a reset returns)."""
    return observe(cfg, state, state.alive, state.alive)


def step(cfg: SwarmConfig, state: SwarmState, default_sim: SimData, action: jax.Array) -> tuple[SwarmState, tuple]:
    """One env step of every world: returns (state, (obs, reward, terminated, truncated, info)), all (W, D, ...).

    A drone that crashes this step is terminated and gets its last real observation; from the next
    step on it is dead: zero observation, zero reward, ignored action, no contacts, frozen in place.
    Live drones see only live neighbours. With `cfg.autoreset`, worlds whose episode ended are reset
    in the same step; their last observations are in `info["final_obs"]`.
    """
    action, nonfinite = sanitize_action(action.astype(state.prev_action.dtype), state.alive)
    stepped, out = evaluate(cfg, state, advance(cfg, state.sim, action), action)
    info = out["info"] | {"action_nonfinite": nonfinite}
    obs = observe(cfg, stepped, info["was_alive"], stepped.alive)
    if cfg.autoreset:
        ended = info["world_done"]
        info = info | {"final_obs": obs}
        stepped = reset_worlds(cfg, stepped, default_sim, ended)
        fresh = observe_state(cfg, stepped)
        obs = jnp.where(ended[:, None, None], fresh, obs)
    return stepped, (obs, out["reward"], out["terminated"], out["truncated"], info)
