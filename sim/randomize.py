"""Randomization as reset stages: `fn(data, mask) -> data`, touching only the masked worlds.

Add one to a sim and rebuild its reset:

    sim.reset_pipeline["randomize_mass"] = randomize_mass(0.9, 1.1)
    sim.build_reset_fn()

Each stage scales the nominal values (the reset restores them first), so randomization never
compounds over episodes. Randomness comes from the sim's one key, split at every use.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim.params import derive_params
from sim.rotation import quat_multiply
from sim.state import SimData
from sim.step import ResetStageFn


def _check_range(low: float, high: float, name: str, positive: bool = False) -> None:
    if not (low <= high):
        raise ValueError(f"{name}: expected low <= high, got low={low}, high={high}")
    if positive and low <= 0:
        raise ValueError(f"{name}: expected a positive scale range, got low={low}")


def _split(data: SimData) -> tuple[SimData, jax.Array]:
    key, sub = jax.random.split(data.core.rng_key)
    return data.replace(core=data.core.replace(rng_key=key)), sub


def _masked(mask: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
    return jnp.where(mask.reshape(mask.shape + (1,) * (new.ndim - 1)), new, old)


def _scale_stage(field: str, low: float, high: float, per_axis: bool) -> ResetStageFn:
    def stage(data: SimData, mask: jax.Array) -> SimData:
        data, key = _split(data)
        value = getattr(data.params, field)
        w, d = value.shape[:2]
        shape = (w, d, *value.shape[2:]) if per_axis else (w, d) + (1,) * (value.ndim - 2)
        scale = jax.random.uniform(key, shape, value.dtype, low, high)
        params = derive_params(data.params.replace(**{field: _masked(mask, value * scale, value)}))
        return data.replace(params=params)

    stage.__name__ = f"randomize_{field}"
    return stage


def randomize_mass(low: float = 0.9, high: float = 1.1) -> ResetStageFn:
    """Scale each drone's mass by a factor drawn uniformly from [low, high]."""
    _check_range(low, high, "randomize_mass", positive=True)
    return _scale_stage("mass", low, high, per_axis=False)


def randomize_inertia(low: float = 0.9, high: float = 1.1) -> ResetStageFn:
    """Scale each drone's inertia matrix by one factor from [low, high] (keeps it symmetric positive)."""
    _check_range(low, high, "randomize_inertia", positive=True)
    return _scale_stage("J", low, high, per_axis=False)


def randomize_motor_coef(low: float = 0.95, high: float = 1.05) -> ResetStageFn:
    """Scale each drone's thrust curve by a factor from [low, high] (first_principles only)."""
    _check_range(low, high, "randomize_motor_coef", positive=True)
    return _scale_stage("thrust_coef", low, high, per_axis=False)


def randomize_initial_state(
    pos_offset: float = 0.0, vel: float = 0.0, angle: float = 0.0, ang_vel: float = 0.0
) -> ResetStageFn:
    """Perturb the start state uniformly: position offset [m], velocity [m/s], roll/pitch/yaw [rad], body rate [rad/s].

    Each argument is the half-width of a symmetric range per axis.
    """
    for name, v in (("pos_offset", pos_offset), ("vel", vel), ("angle", angle), ("ang_vel", ang_vel)):
        if not v >= 0:
            raise ValueError(f"randomize_initial_state: {name} must be >= 0, got {v}")

    def randomize_initial_state_stage(data: SimData, mask: jax.Array) -> SimData:
        data, key = _split(data)
        s = data.states
        k_pos, k_vel, k_ang, k_rate = jax.random.split(key, 4)
        u = lambda k, x, r: jax.random.uniform(k, x.shape, x.dtype, -r, r)  # noqa: E731
        half = 0.5 * u(k_ang, s.pos, angle)
        # Small-angle-exact composition of three axis rotations as one quaternion per drone.
        q = s.quat
        for axis in (2, 1, 0):
            axis_q = (
                jnp.zeros_like(q).at[..., axis].set(jnp.sin(half[..., axis])).at[..., 3].set(jnp.cos(half[..., axis]))
            )
            q = quat_multiply(q, axis_q)
        new = s.replace(
            pos=s.pos + u(k_pos, s.pos, pos_offset),
            vel=s.vel + u(k_vel, s.vel, vel),
            quat=q,
            ang_vel=s.ang_vel + u(k_rate, s.ang_vel, ang_vel),
        )
        states = jax.tree.map(lambda n, o: _masked(mask, n, o), new, s)
        return data.replace(states=states)

    return randomize_initial_state_stage
