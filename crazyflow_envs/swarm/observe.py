"""Per-drone observations: own state, slot error, K nearest neighbours (padded, masked), global features."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs.swarm.formation import SHAPES
from crazyflow_envs.tasks.task import ANG_VEL_LIMIT, POS_LIMIT, VEL_LIMIT
from sim.collision import pair_distances

if TYPE_CHECKING:
    from crazyflow_envs.swarm.core import SwarmConfig, SwarmState

#: (name, size, limit) of the own-state block, in observation order.
OWN_FIELDS = (
    ("slot_error", 3, POS_LIMIT),  # slot - pos, world frame [m]
    ("vel", 3, VEL_LIMIT),  # world frame [m/s]
    ("quat", 4, 1.0),  # body-to-world, scalar-last
    ("ang_vel", 3, ANG_VEL_LIMIT),  # body frame [rad/s]
    ("height", 1, POS_LIMIT),  # z [m]
    ("prev_action", 4, 1.0),
)
#: (name, size, limit) of each neighbour's block, nearest neighbour first.
NEIGHBOR_FIELDS = (
    ("rel_pos", 3, POS_LIMIT),  # neighbour - own position, world frame [m]
    ("rel_vel", 3, 2 * VEL_LIMIT),  # neighbour - own velocity [m/s]
    ("mask", 1, 1.0),  # 1 for a real neighbour, 0 for padding
)
#: (name, size, limit) of the optional global block (needs no communication: clock and the task).
GLOBAL_FIELDS = (
    ("time_fraction", 1, 1.0),  # steps / max_episode_steps
    ("shape", len(SHAPES), 1.0),  # one-hot formation shape
    ("spacing", 1, POS_LIMIT),  # slot spacing [m]
)


_NONNEGATIVE = {name for name, _, _ in GLOBAL_FIELDS}


def obs_layout(cfg: SwarmConfig) -> list[tuple[str, int, float]]:
    """Every (name, size, limit) block of one observation vector, in order."""
    nb = [(f"neighbor_{k}/{n}", s, lim) for k in range(cfg.n_neighbors) for n, s, lim in NEIGHBOR_FIELDS]
    return list(OWN_FIELDS) + nb + (list(GLOBAL_FIELDS) if cfg.global_obs else [])


def obs_limits(cfg: SwarmConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 bounds of one observation vector; masks and global features are >= 0."""
    low, high = [], []
    for name, size, limit in obs_layout(cfg):
        nonnegative = name.endswith("mask") or name in _NONNEGATIVE
        high.append(np.full(size, limit, np.float32))
        low.append(np.full(size, 0.0 if nonnegative else -limit, np.float32))
    return np.concatenate(low), np.concatenate(high)


def obs_space(cfg: SwarmConfig) -> spaces.Box:
    """Observation space of one drone."""
    low, high = obs_limits(cfg)
    return spaces.Box(low, high, dtype=np.float32)


def neighbors(cfg: SwarmConfig, state: SwarmState, visible: jax.Array) -> jax.Array:
    """(W, D, K * 7) blocks of the K nearest visible drones within `neighbor_range`, zero-padded."""
    s = state.sim.states
    w, d = visible.shape
    pair = visible[:, None, :] & jnp.ones((w, d, d), bool)
    dist = jnp.where(pair, pair_distances(s.pos), jnp.inf)
    dist = jnp.where(dist <= cfg.neighbor_range, dist, jnp.inf)
    k = min(cfg.n_neighbors, d)
    neg, idx = jax.lax.top_k(-dist, k)  # (W, D, k), nearest first
    mask = jnp.isfinite(neg)[..., None]
    gather = jax.vmap(lambda x, i: x[i])  # per world: (D, 3)[(D, k)] -> (D, k, 3)
    rel_pos = gather(s.pos, idx) - s.pos[:, :, None]
    rel_vel = gather(s.vel, idx) - s.vel[:, :, None]
    block = jnp.where(mask, jnp.concatenate([rel_pos, rel_vel, jnp.ones_like(rel_pos[..., :1])], -1), 0.0)
    block = jnp.pad(block, ((0, 0), (0, 0), (0, cfg.n_neighbors - k), (0, 0)))
    return block.reshape(w, d, -1)


def observe(cfg: SwarmConfig, state: SwarmState, own: jax.Array, visible: jax.Array) -> jax.Array:
    """(W, D, obs_dim) float32 observations.

    Drones outside `own` (W, D) get zeros, and only drones in `visible` (W, D) appear as neighbours.
    """
    s = state.sim.states
    parts = [
        state.slots - s.pos,
        s.vel,
        s.quat,
        s.ang_vel,
        s.pos[..., 2:3],
        state.prev_action,
        neighbors(cfg, state, visible),
    ]
    if cfg.global_obs:
        w, d = own.shape
        frac = (state.steps / cfg.max_episode_steps).astype(s.pos.dtype)
        glob = jnp.concatenate([frac[:, None], jax.nn.one_hot(state.shape, len(SHAPES), dtype=s.pos.dtype),
                                state.spacing[:, None]], -1)  # fmt: skip
        parts.append(jnp.broadcast_to(glob[:, None], (w, d, glob.shape[-1])))
    obs = jnp.concatenate(parts, -1)
    low, high = obs_limits(cfg)
    obs = jnp.clip(jnp.nan_to_num(obs), low, high).astype(jnp.float32)
    return jnp.where(own[..., None], obs, 0.0)
