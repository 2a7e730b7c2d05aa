"""Map normalised actions in [-1, 1]^4 to simulator commands, per control mode.

Every mapping is centred on hover: the zero action holds the drone level at hover thrust, so a
fresh policy starts near a sensible behaviour instead of falling or shooting up.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sim import Control, Dynamics
from sim.models import dynamics_model
from sim.params import SimParams, rpm_for_thrust
from sim.state import SimData

ACTION_SIZE = 4


@dataclasses.dataclass(frozen=True)
class ActionScale:
    """How far a full action (+-1) moves each command away from hover.

    Attributes:
        max_tilt: roll and pitch at |a| = 1 [rad] (attitude control).
        max_yaw: yaw at |a| = 1 [rad] (attitude and state control).
        max_offset: position setpoint offset from the current position at |a| = 1 [m] (state control).
        max_torque: body torque at |a| = 1 [N m] (force_torque control).
        max_rate: body rates [wx, wy, wz] at |a| = 1 [rad/s] (body_rate control).

    """

    max_tilt: float = float(np.pi / 6)
    max_yaw: float = float(np.pi)
    max_offset: float = 0.5
    max_torque: float = 2e-3
    max_rate: tuple[float, float, float] = (float(np.pi), float(np.pi), float(np.pi / 2))


def hover_thrust(params: SimParams, dynamics: Dynamics | str) -> jax.Array:
    """Collective thrust command that balances gravity, per world and drone (..., 1) [N]."""
    return dynamics_model(dynamics).hover_thrust(params)


def _thrust(params: SimParams, dynamics: Dynamics, a: jax.Array) -> jax.Array:
    """Thrust symmetric around hover, reaching the nearer motor limit at |a| = 1 [N]."""
    hover = hover_thrust(params, dynamics)
    half = jnp.minimum(hover - 4 * params.thrust_min, 4 * params.thrust_max - hover)
    return hover + a * half


def action_to_command(
    action: jax.Array, data: SimData, control: Control, dynamics: Dynamics, scale: ActionScale
) -> jax.Array:
    """Command (W, D, k) for the sim's control mode from actions (W, D, 4) clipped to [-1, 1]."""
    a, p = action, data.params
    if control == Control.attitude:
        angles = a[..., :3] * jnp.array([scale.max_tilt, scale.max_tilt, scale.max_yaw])
        return jnp.concatenate([angles, _thrust(p, dynamics, a[..., 3:4])], axis=-1)
    if control == Control.body_rate:
        rates = a[..., :3] * jnp.array(scale.max_rate)
        return jnp.concatenate([rates, _thrust(p, dynamics, a[..., 3:4])], axis=-1)
    if control == Control.state:
        target = data.states.pos + scale.max_offset * a[..., :3]
        zeros = jnp.zeros_like(target)
        return jnp.concatenate([target, zeros, zeros, scale.max_yaw * a[..., 3:4], zeros], axis=-1)
    if control == Control.force_torque:
        return jnp.concatenate([_thrust(p, dynamics, a[..., :1]), scale.max_torque * a[..., 1:]], axis=-1)
    hover_rpm = rpm_for_thrust(p.thrust_coef, hover_thrust(p, dynamics) / 4)
    half = jnp.minimum(hover_rpm - p.rpm_min, p.rpm_max - hover_rpm)
    return hover_rpm + a * half
