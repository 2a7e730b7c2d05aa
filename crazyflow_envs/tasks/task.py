"""The task interface: a handful of small pure functions over the sim data and a task-state pytree.

A task is a frozen (hashable) dataclass of static settings. Everything that changes during an
episode (goals, trajectory phase, hold counters) lives in its state pytree, and the randomisation
ranges live in a dict of arrays (`ranges`) so that `reset(options=...)` can change them without
recompiling the step.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from crazyflow_envs import draws
from crazyflow_envs.visuals import Visual
from sim import fastmath
from sim.rotation import quat_from_rotvec, quat_multiply, quat_to_matrix
from sim.state import SimData

Ranges = dict[str, jax.Array]

#: Observation limits. Values beyond them are clipped: a drone that far out has crashed anyway.
POS_LIMIT = 10.0  # [m]
VEL_LIMIT = 20.0  # [m/s]
ANG_VEL_LIMIT = 100.0  # [rad/s]


def box(limit: float, size: int) -> spaces.Box:
    """Symmetric float32 Box of `size` entries."""
    return spaces.Box(-limit, limit, (size,), np.float32)


def base_obs_space() -> dict[str, spaces.Box]:
    """Observation entries every task has."""
    return {
        "pos": box(POS_LIMIT, 3),
        "quat": box(1.0, 4),
        "vel": box(VEL_LIMIT, 3),
        "ang_vel": box(ANG_VEL_LIMIT, 3),
    }


TaskState = Any  # a pytree of (W, ...) arrays


@dataclasses.dataclass(frozen=True)
class Task:
    """Base task: start-state sampling, observation, crash termination, common reward terms.

    Attributes:
        env_freq: env step rate [Hz] (set by the env).
        max_episode_steps: episode length in env steps (set by the env).
        bounds: half-extent of the allowed box |x|, |y| [m] and its height z_max [m].
        max_tilt_crash: tilt of the body z axis from vertical that counts as flipped [rad].
        floor_crash_speed: downward speed at touchdown above which the drone crashed [m/s].
        crash_on_floor: any floor contact terminates (tasks that never land).
        weights: reward-term weights, as (name, weight) pairs.

    """

    env_freq: int = 50
    max_episode_steps: int = 250
    bounds: tuple[float, float] = (3.0, 4.0)
    max_tilt_crash: float = float(np.deg2rad(100.0))
    floor_crash_speed: float = 0.5
    crash_on_floor: bool = True
    weights: tuple[tuple[str, float], ...] = ()

    # -- configuration -------------------------------------------------------------------------

    def default_ranges(self) -> dict[str, np.ndarray]:
        """Randomisation ranges {name: array}; `reset(options=...)` may override any of them."""
        return {
            "pos_min": np.array([-1.0, -1.0, 1.0]),
            "pos_max": np.array([1.0, 1.0, 2.0]),
            "vel_min": np.full(3, -0.5),
            "vel_max": np.full(3, 0.5),
            "max_start_angle": np.array([0.2]),
        }

    def extra_obs_space(self) -> dict[str, spaces.Box]:
        """Task-specific observation entries for one env."""
        return {}

    def init_state(self, n_worlds: int) -> TaskState:
        """Task state of `n_worlds` worlds before the first reset."""
        return {}

    # -- pure functions ------------------------------------------------------------------------

    def reset(self, key: jax.Array, sim: SimData, task_state: TaskState, ranges: Ranges) -> tuple[SimData, TaskState]:
        """Sample a new episode for every world (the caller keeps only the masked ones)."""
        return sample_start_state(key, sim, ranges), task_state

    def observe(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, jax.Array]:
        """Task-specific observation entries (W, ...)."""
        return {}

    def update(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> TaskState:
        """Advance the task state after a step (counters, trackers)."""
        return task_state

    def crashed(self, prev: SimData, sim: SimData, task_state: TaskState) -> jax.Array:
        """(W,) bool: the episode ends in failure (crash, out of bounds, flipped, diverged)."""
        return crashed(self, prev, sim)

    def finished(self, sim: SimData, task_state: TaskState) -> jax.Array:
        """(W,) bool: the episode ends because the task is complete (e.g. landed)."""
        return jnp.zeros(sim.states.pos.shape[0], bool)

    def reward_terms(
        self, prev: SimData, sim: SimData, task_state: TaskState, action: jax.Array, prev_action: jax.Array,
        crash: jax.Array,
    ) -> dict[str, jax.Array]:  # fmt: skip
        """Named reward terms (W,) before weighting; `crash` flags worlds that crashed this step."""
        return common_terms(sim, action, prev_action, crash)

    def success(self, sim: SimData, task_state: TaskState, steps: jax.Array, done: jax.Array) -> jax.Array:
        """(W,) bool `info["is_success"]`."""
        return jnp.zeros(steps.shape, bool)

    # -- recording (crazyflow_envs.visuals) ----------------------------------------------------

    def visuals(self, sim: SimData, task_state: TaskState, steps: jax.Array) -> dict[str, Visual]:
        """What a recording draws at every logged step: {entity name: visual}, arrays with the world axis."""
        return {}

    def static_visuals(self) -> dict[str, Visual]:
        """What a recording draws once per world (arrays without the world axis), e.g. a reference lap."""
        return {}


def sample_start_state(key: jax.Array, sim: SimData, ranges: Ranges) -> SimData:
    """Uniform start position and velocity, random tilt up to `max_start_angle` [rad], yaw uniform."""
    s = sim.states
    # One draw for everything: each random call is a handful of kernels, and the autoreset runs
    # this at every env step (BENCHMARKS.md, "Env step").
    u = draws.uniform(key, (s.pos.shape[0], 1, 9), s.pos.dtype)
    pos = ranges["pos_min"] + u[..., 0:3] * (ranges["pos_max"] - ranges["pos_min"])
    vel = ranges["vel_min"] + u[..., 3:6] * (ranges["vel_max"] - ranges["vel_min"])
    sin_h, cos_h = fastmath.sincos(2 * jnp.pi * u[..., 6:7])  # tilt axis: a uniform horizontal direction
    tilt = u[..., 7:8] * ranges["max_start_angle"]
    yaw = jnp.pi * (2 * u[..., 8:9] - 1)
    zeros = jnp.zeros_like(tilt)
    yaw_quat = quat_from_rotvec(jnp.concatenate([zeros, zeros, yaw], axis=-1))
    quat = quat_multiply(yaw_quat, quat_from_rotvec(jnp.concatenate([cos_h, sin_h, zeros], axis=-1) * tilt))
    return sim.replace(states=s.replace(pos=pos, vel=vel, quat=quat))


def uprightness(sim: SimData) -> jax.Array:
    """(W,) cosine of the tilt: z component of the body z axis."""
    return quat_to_matrix(sim.states.quat[:, 0])[..., 2, 2]


def crashed(task: Task, prev: SimData, sim: SimData) -> jax.Array:
    """(W,) bool: out of bounds, flipped, hit the floor too fast (or at all), or diverged."""
    pos = sim.states.pos[:, 0]
    half, z_max = task.bounds
    out = (jnp.abs(pos[:, 0]) > half) | (jnp.abs(pos[:, 1]) > half) | (pos[:, 2] > z_max)
    flipped = uprightness(sim) < jnp.cos(task.max_tilt_crash)
    on_floor = pos[:, 2] <= 0.0
    impact = on_floor & (prev.states.vel[:, 0, 2] < -task.floor_crash_speed)
    floor = on_floor if task.crash_on_floor else impact
    return out | flipped | floor | ~is_finite(sim)


def finite_drones(sim: SimData) -> jax.Array:
    """(W, D) bool: every state entry of the drone is finite."""
    s = sim.states
    leaves = (s.pos, s.quat, s.vel, s.ang_vel, s.rotor_vel)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x), axis=-1) for x in leaves]), axis=0)


def is_finite(sim: SimData) -> jax.Array:
    """(W,) bool: every state entry of the world is finite."""
    return jnp.all(finite_drones(sim), axis=1)


def common_terms(sim: SimData, action: jax.Array, prev_action: jax.Array, crash: jax.Array) -> dict[str, jax.Array]:
    """Terms every task shares: spin, action rate and the crash indicator."""
    ang_vel = jnp.nan_to_num(sim.states.ang_vel[:, 0], posinf=0.0, neginf=0.0)
    return {
        "spin": jnp.linalg.norm(ang_vel, axis=-1),
        "action_rate": jnp.sum((action - prev_action) ** 2, axis=-1),
        "crash": crash.astype(sim.states.pos.dtype),
    }
