"""Mellinger controller stages as pure functions (MODELS.md section 7).

Each function works on one drone or on any batch of drones (leading axes broadcast) and takes its
gains as `params`, a `MellingerParams`; `sim.control.parametrize` binds them for a drone by name.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from sim import fastmath
from sim.params import check_drone, controller_table, mixing_matrix
from sim.rotation import euler_to_matrix, heading, matmul_t, matrix_to_euler, quat_to_matrix

_MIX = mixing_matrix()


@dataclasses.dataclass(frozen=True, eq=False)
class MellingerParams:
    """Gains and limits of the Mellinger controller for one drone type (compile-time constants)."""

    mass: float  # controller's own mass [kg]; differs from the plant on purpose
    thrust_scale: float  # firmware PWM round trip mass_thrust * 4 thrust_max / pwm_max [-]
    pwm_min: float  # [PWM]
    pwm_max: float  # [PWM]
    thrust_min: float  # per motor [N]
    thrust_max: float  # per motor [N]
    arm_length: float  # [m]
    yaw_torque_per_thrust: float  # kappa [m]
    thrust_coef: np.ndarray  # (3,) [N, N/RPM, N/RPM^2]
    gravity: np.ndarray  # (3,) [m/s^2]
    torque_pwm_max: np.ndarray  # (3,) [PWM]
    kp: np.ndarray  # (3,) [N/m]
    kd: np.ndarray  # (3,) [N/(m/s)]
    ki: np.ndarray  # (3,) [N/(m s)]
    pos_integral_limit: np.ndarray  # (3,) [m s]
    kR: np.ndarray  # (3,) [PWM]
    kw: np.ndarray  # (3,) [PWM s/rad]
    ki_m: np.ndarray  # (3,) [PWM/s]
    kd_omega: np.ndarray  # (3,) [PWM s^2/rad]
    att_integral_limit: np.ndarray  # (3,) [s]


def load_mellinger_params(drone: str) -> MellingerParams:
    """Mellinger gains of `drone` from `controllers.toml`, in the current default float precision.

    One cached object per drone and precision: JAX caches constants captured from NumPy arrays
    across `jax.enable_x64` contexts, so float32 and float64 traces must not share arrays.
    """
    return _load_mellinger_params(drone, bool(jax.config.jax_enable_x64))


@functools.cache
def _load_mellinger_params(drone: str, x64: bool) -> MellingerParams:
    check_drone(drone)
    core = controller_table()["mellinger"][drone]
    pos, att = core["state2attitude"], core["attitude2force_torque"]
    arr = functools.partial(np.asarray, dtype=np.float64 if x64 else np.float32)
    return MellingerParams(
        mass=float(core["mass"]),
        thrust_scale=float(core["mass_thrust"] * 4 * core["thrust_max"] / core["pwm_max"]),
        pwm_min=float(core["pwm_min"]),
        pwm_max=float(core["pwm_max"]),
        thrust_min=float(core["thrust_min"]),
        thrust_max=float(core["thrust_max"]),
        arm_length=float(core["arm_length"]),
        yaw_torque_per_thrust=float(core["yaw_torque_per_thrust"]),
        thrust_coef=arr(core["thrust_coef"]),
        gravity=arr(core["gravity"]),
        torque_pwm_max=arr(core["torque_pwm_max"]),
        kp=arr(pos["kp"]),
        kd=arr(pos["kd"]),
        ki=arr(pos["ki"]),
        pos_integral_limit=arr(pos["integral_limit"]),
        kR=arr(att["kR"]),
        kw=arr(att["kw"]),
        ki_m=arr(att["ki_m"]),
        kd_omega=arr(att["kd_omega"]),
        att_integral_limit=arr(att["integral_limit"]),
    )


def _unit(v: jax.Array) -> jax.Array:
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def state2attitude(
    pos: jax.Array,
    quat: jax.Array,
    vel: jax.Array,
    cmd: jax.Array,
    pos_err_i: jax.Array | None = None,
    *,
    params: MellingerParams,
    ctrl_freq: float = 100.0,
) -> tuple[jax.Array, jax.Array]:
    """Full-state setpoint -> attitude setpoint.

    Args:
        pos: (..., 3) position, world [m].
        quat: (..., 4) attitude, scalar-last.
        vel: (..., 3) velocity, world [m/s].
        cmd: (..., 13) [x, y, z, vx, vy, vz, ax, ay, az, yaw, roll_rate, pitch_rate, yaw_rate].
        pos_err_i: (..., 3) integral of the position error [m s]; zeros when None.
        params: controller gains.
        ctrl_freq: rate the controller runs at [Hz].

    Returns:
        [roll, pitch, yaw rad, collective thrust N] (..., 4) and the updated integral.
    """
    dt = 1.0 / ctrl_freq
    if pos_err_i is None:
        pos_err_i = jnp.zeros_like(pos)
    e_p = cmd[..., 0:3] - pos
    e_v = cmd[..., 3:6] - vel
    pos_err_i = jnp.clip(pos_err_i + e_p * dt, -params.pos_integral_limit, params.pos_integral_limit)
    force = params.mass * (cmd[..., 6:9] - params.gravity) + params.kp * e_p + params.kd * e_v + params.ki * pos_err_i
    yaw = cmd[..., 9]
    z_d = _unit(force)
    sin_yaw, cos_yaw = fastmath.sincos(yaw)
    x_c = jnp.stack([cos_yaw, sin_yaw, jnp.zeros_like(yaw)], axis=-1)
    y_d = _unit(jnp.cross(z_d, x_c))
    x_d = jnp.cross(y_d, z_d)
    rpy = matrix_to_euler(jnp.stack([x_d, y_d, z_d], axis=-1))
    z_body = quat_to_matrix(quat)[..., :, 2]
    thrust = params.thrust_scale * jnp.sum(force * z_body, axis=-1, keepdims=True)
    return jnp.concatenate([rpy, thrust], axis=-1), pos_err_i


def body_rate2attitude(quat: jax.Array, cmd: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Body-rate setpoint -> the attitude stage's setpoint and body-rate feed-forward.

    The firmware's Mellinger controller has no body-rate mode of its own: a rate setpoint enters
    the attitude loop's angular-velocity error and its derivative (`attitude2force_torque`'s
    `ang_vel_des`), while the loop's attitude terms level the drone at its current yaw. So the
    attitude setpoint is [0, 0, current yaw, thrust] and the feed-forward is the commanded rate.

    Args:
        quat: (..., 4) attitude, scalar-last.
        cmd: (..., 4) [wx, wy, wz rad/s body frame, collective thrust N].

    Returns:
        [roll, pitch, yaw rad, collective thrust N] (..., 4) and the rate setpoint (..., 3) [rad/s].
    """
    yaw = heading(quat[..., 0:1], quat[..., 1:2], quat[..., 2:3], quat[..., 3:4])
    level = jnp.zeros_like(yaw)
    return jnp.concatenate([level, level, yaw, cmd[..., 3:4]], axis=-1), cmd[..., 0:3]


def _vee_of_antisym(mat: jax.Array) -> jax.Array:
    """vee(M - M^T) without the factor 1/2, as in the firmware."""
    return jnp.stack(
        [mat[..., 2, 1] - mat[..., 1, 2], mat[..., 0, 2] - mat[..., 2, 0], mat[..., 1, 0] - mat[..., 0, 1]], axis=-1
    )


def _mix_rows(pwm_per_axis: jax.Array) -> jax.Array:
    """Per-motor contributions sum_k M[k, i] x_k for x (..., 3) -> (..., 4)."""
    return jnp.stack([sum(float(_MIX[k, i]) * pwm_per_axis[..., k] for k in range(3)) for i in range(4)], axis=-1)


def _mix_sum(row: int, per_motor: jax.Array) -> jax.Array:
    """sum_i M[row, i] x_i for x (..., 4) -> (...,), written out so that it fuses."""
    return sum(float(_MIX[row, i]) * per_motor[..., i] for i in range(4))


def attitude2force_torque(
    quat: jax.Array,
    ang_vel: jax.Array,
    cmd: jax.Array,
    r_int_error: jax.Array | None = None,
    prev_ang_vel: jax.Array | None = None,
    prev_ang_vel_des: jax.Array | None = None,
    ang_vel_des: jax.Array | None = None,
    *,
    params: MellingerParams,
    ctrl_freq: float = 500.0,
) -> tuple[jax.Array, jax.Array]:
    """Attitude setpoint -> collective thrust and body torques, through the firmware's PWM mixing.

    Args:
        quat: (..., 4) attitude, scalar-last.
        ang_vel: (..., 3) body rates [rad/s].
        cmd: (..., 4) [roll, pitch, yaw rad, collective thrust N].
        r_int_error: (..., 3) integral of the rotation error [s]; zeros when None.
        prev_ang_vel: (..., 3) body rates at the previous tick; zeros when None.
        prev_ang_vel_des: (..., 3) rate setpoint at the previous tick; zeros when None.
        ang_vel_des: (..., 3) body-rate setpoint (feed-forward) [rad/s]; zeros when None.
        params: controller gains.
        ctrl_freq: rate the controller runs at [Hz].

    Returns:
        [collective thrust N, tx, ty, tz N m] (..., 4) and the updated rotation-error integral.
    """
    dt = 1.0 / ctrl_freq
    zeros = jnp.zeros_like(ang_vel)
    r_int_error = zeros if r_int_error is None else r_int_error
    prev_ang_vel = zeros if prev_ang_vel is None else prev_ang_vel
    prev_ang_vel_des = zeros if prev_ang_vel_des is None else prev_ang_vel_des
    ang_vel_des = zeros if ang_vel_des is None else ang_vel_des

    thrust = cmd[..., 3:4]
    rot = quat_to_matrix(quat)
    rot_des = euler_to_matrix(cmd[..., :3])
    rot_err = matmul_t(rot_des, rot)
    e_r = _vee_of_antisym(rot_err)
    e_w = ang_vel_des - ang_vel
    delta = ((ang_vel_des - prev_ang_vel_des) - (ang_vel - prev_ang_vel)) / dt
    delta = delta * jnp.array([1.0, 1.0, 0.0], delta.dtype)  # no derivative term on yaw
    r_int_error = jnp.clip(r_int_error - e_r * dt, -params.att_integral_limit, params.att_integral_limit)
    tau = -params.kR * e_r + params.kw * e_w + params.ki_m * r_int_error + params.kd_omega * delta
    tau = jnp.clip(tau, -params.torque_pwm_max, params.torque_pwm_max)
    tau = jnp.where(thrust > 0, tau, 0.0)

    pwm = thrust / 4 * params.pwm_max / params.thrust_max + _mix_rows(tau * jnp.array([0.5, 0.5, 1.0]))
    all_zero = jnp.all(pwm == 0, axis=-1, keepdims=True)
    pwm = jnp.where(all_zero, pwm, jnp.clip(pwm, params.pwm_min, params.pwm_max))
    motor_force = pwm * params.thrust_max / params.pwm_max
    arm, kappa = params.arm_length, params.yaw_torque_per_thrust
    torques = jnp.stack(
        [arm * _mix_sum(0, motor_force), arm * _mix_sum(1, motor_force), kappa * _mix_sum(2, motor_force)], -1
    )
    force_torque = jnp.concatenate([jnp.sum(motor_force, axis=-1, keepdims=True), torques], axis=-1)
    return force_torque, r_int_error


def force_torque2rotor_vel(force_torque: jax.Array, *, params: MellingerParams) -> jax.Array:
    """Collective thrust [N] and body torques [N m] (..., 4) -> rotor speeds [RPM] (..., 4).

    Inverts the mixing exactly, clips each motor force to [thrust_min, thrust_max] (all zero when
    the thrust is zero) and solves the thrust polynomial for the speed.
    """
    thrust = force_torque[..., 0:1]
    scaled = force_torque[..., 1:4] / jnp.array([params.arm_length, params.arm_length, params.yaw_torque_per_thrust])
    motor_force = (thrust + _mix_rows(scaled)) / 4.0
    motor_force = jnp.where(thrust == 0, 0.0, jnp.clip(motor_force, params.thrust_min, params.thrust_max))
    k0, k1, k2 = params.thrust_coef
    return (-k1 + jnp.sqrt(jnp.maximum(k1 * k1 - 4 * k2 * (k0 - motor_force), 0.0))) / (2 * k2)
