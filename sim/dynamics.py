"""Dynamics models: pure functions (state, command, params) -> state derivative.

Equations and conventions follow MODELS.md sections 3 and 4. Every function broadcasts over any
leading batch axes, so the same code serves one drone and (n_worlds, n_drones) drones.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from sim.config import Dynamics
from sim.params import SimParams, mixing_matrix
from sim.rotation import (
    ang_acc_from_sincos,
    euler_rates_from_sincos,
    euler_sincos,
    matvec,
    matvec_t,
    quat_to_euler,
    quat_to_matrix,
)
from sim.state import SimState, SimStateDeriv

DynamicsFn = Callable[[SimState, jax.Array, SimParams], SimStateDeriv]

RPM_TO_RAD_S = 2.0 * jnp.pi / 60.0
_MIX = mixing_matrix()  # (3, 4) rows roll, pitch, yaw; numpy, so it is a compile-time constant


def _poly2(coef: jax.Array, x: jax.Array) -> jax.Array:
    """c0 + c1 x + c2 x^2 with coefficients (..., 3) and x (..., 4)."""
    return coef[..., 0:1] + coef[..., 1:2] * x + coef[..., 2:3] * x * x


def rotor_thrusts(params: SimParams, rpm: jax.Array) -> jax.Array:
    """Thrust of each rotor, k0 + k1 w + k2 w^2 [N], at rotor speeds `rpm` (..., 4) [RPM]."""
    return _poly2(params.thrust_coef, rpm)


def _mix(row: int, per_motor: jax.Array) -> jax.Array:
    """Signed sum over motors with one row of the mixing matrix, (..., 4) -> (...,)."""
    m = [float(x) for x in _MIX[row]]
    return m[0] * per_motor[..., 0] + m[1] * per_motor[..., 1] + m[2] * per_motor[..., 2] + m[3] * per_motor[..., 3]


def _body_drag(rot: jax.Array, drag_matrix: jax.Array, vel: jax.Array) -> jax.Array:
    """World-frame drag force R C R^T v [N] of a body-frame drag matrix C."""
    return matvec(rot, matvec(drag_matrix, matvec_t(rot, vel)))


def first_principles(state: SimState, rotor_cmd: jax.Array, params: SimParams) -> SimStateDeriv:
    """Rigid body driven by four rotor speeds (MODELS.md section 3).

    Args:
        state: current state; `rotor_vel` is the rotor state [RPM].
        rotor_cmd: (..., 4) commanded rotor speeds [RPM], already clipped to the motor range.
        params: physical parameters with the first_principles fields set.
    """
    rpm = state.rotor_vel
    diff, diff_sq = rotor_cmd - rpm, rotor_cmd * rotor_cmd - rpm * rpm
    rise, fall = params.rotor_dyn_rise, params.rotor_dyn_fall
    rotor_acc = jnp.where(
        rotor_cmd > rpm,
        rise[..., 0:1] * diff + rise[..., 1:2] * diff_sq,
        fall[..., 0:1] * diff + fall[..., 1:2] * diff_sq,
    )
    thrusts = rotor_thrusts(params, rpm)  # (..., 4) [N]
    drags = _poly2(params.torque_coef, rpm)  # (..., 4) [N m]
    rot = quat_to_matrix(state.quat)
    thrust_world = rot[..., :, 2] * jnp.sum(thrusts, axis=-1, keepdims=True)
    force = thrust_world + _body_drag(rot, params.drag_matrix, state.vel) + state.force
    acc = params.gravity + force / params.mass

    arm = params.arm_length[..., 0]
    w = state.ang_vel
    # Propeller angular momentum about body z; rotor i spins about +z_body with sign -M[2, i].
    h = params.prop_inertia[..., 0] * _mix(2, rpm * RPM_TO_RAD_S)
    h_dot = params.prop_inertia[..., 0] * _mix(2, rotor_acc * RPM_TO_RAD_S)
    torque = jnp.stack(
        [
            arm * _mix(0, thrusts) + w[..., 1] * h,
            arm * _mix(1, thrusts) - w[..., 0] * h,
            _mix(2, drags) + h_dot,
        ],
        axis=-1,
    )
    torque = torque + matvec_t(rot, state.torque) - jnp.cross(w, matvec(params.J, w))
    ang_acc = matvec(params.J_inv, torque)
    return SimStateDeriv(vel=state.vel, ang_vel=w, acc=acc, ang_acc=ang_acc, rotor_acc=rotor_acc)


def _so_rpy_common(
    state: SimState, rpyt_cmd: jax.Array, params: SimParams, thrust: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Shared part of the fitted models: (rotation matrix, collective force world [N], body ang acc)."""
    rot = quat_to_matrix(state.quat)
    # The angles themselves need atan2 and asin; their sines and cosines come from `rot` without
    # further trigonometric calls, which are scalar and costly on the CPU (sim/rotation.py).
    rpy, sincos = quat_to_euler(state.quat), euler_sincos(rot)
    rpy_dot = euler_rates_from_sincos(sincos, state.ang_vel)
    rpy_ddot = params.rpy_coef * rpy + params.rpy_rate_coef * rpy_dot + params.rpy_cmd_coef * rpyt_cmd[..., :3]
    ang_acc = ang_acc_from_sincos(sincos, rpy_dot, rpy_ddot) + matvec(params.J_inv, matvec_t(rot, state.torque))
    force = rot[..., :, 2] * (params.thrust_offset + params.thrust_gain * thrust) + state.force
    return rot, force, ang_acc


def so_rpy(state: SimState, rpyt_cmd: jax.Array, params: SimParams) -> SimStateDeriv:
    """Fitted second-order attitude response, thrust applied at once (MODELS.md section 4).

    Args:
        state: current state; the rotor state is unused (its derivative is 0).
        rpyt_cmd: (..., 4) [roll, pitch, yaw rad, collective thrust N], thrust already clipped.
        params: physical parameters with the so_rpy fields set.
    """
    _, force, ang_acc = _so_rpy_common(state, rpyt_cmd, params, rpyt_cmd[..., 3:4])
    acc = params.gravity + force / params.mass
    return SimStateDeriv(state.vel, state.ang_vel, acc, ang_acc, jnp.zeros_like(state.rotor_vel))


def so_rpy_rotor(state: SimState, rpyt_cmd: jax.Array, params: SimParams) -> SimStateDeriv:
    """so_rpy with a first-order lag on the collective thrust, stored in every rotor entry [N]."""
    thrust = state.rotor_vel[..., 0:1]
    _, force, ang_acc = _so_rpy_common(state, rpyt_cmd, params, thrust)
    acc = params.gravity + force / params.mass
    thrust_dot = params.thrust_lag_coef * (rpyt_cmd[..., 3:4] - thrust)
    return SimStateDeriv(state.vel, state.ang_vel, acc, ang_acc, jnp.broadcast_to(thrust_dot, state.rotor_vel.shape))


def so_rpy_rotor_drag(state: SimState, rpyt_cmd: jax.Array, params: SimParams) -> SimStateDeriv:
    """so_rpy_rotor plus linear body-frame drag R C R^T v."""
    thrust = state.rotor_vel[..., 0:1]
    rot, force, ang_acc = _so_rpy_common(state, rpyt_cmd, params, thrust)
    force = force + _body_drag(rot, params.drag_matrix, state.vel)
    acc = params.gravity + force / params.mass
    thrust_dot = params.thrust_lag_coef * (rpyt_cmd[..., 3:4] - thrust)
    return SimStateDeriv(state.vel, state.ang_vel, acc, ang_acc, jnp.broadcast_to(thrust_dot, state.rotor_vel.shape))


DYNAMICS: dict[Dynamics, DynamicsFn] = {
    Dynamics.first_principles: first_principles,
    Dynamics.so_rpy: so_rpy,
    Dynamics.so_rpy_rotor: so_rpy_rotor,
    Dynamics.so_rpy_rotor_drag: so_rpy_rotor_drag,
}
