"""Quaternion helpers for the hot path; quaternions are scalar-last [qx, qy, qz, qw] throughout.

Conversions to and from Euler angles and matrices outside the step use
`jax.scipy.spatial.transform.Rotation`. The few operations the step needs on every drone at every
sub-step are written out here as plain elementwise arithmetic, because XLA fuses those into the
surrounding kernel, while `Rotation` normalises on construction and adds work the step does not need.
Their sines, cosines and arctangents come from `sim.fastmath`, which XLA vectorises on the CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim import fastmath
from sim.fastmath import half_angle_terms


def quat_multiply(q: jax.Array, p: jax.Array) -> jax.Array:
    """Hamilton product q (x) p of scalar-last quaternions, shape (..., 4)."""
    x1, y1, z1, w1 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    x2, y2, z2, w2 = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return jnp.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def quat_from_rotvec(rotvec: jax.Array) -> jax.Array:
    """Unit quaternion of a rotation vector [rad], shape (..., 3) -> (..., 4); smooth at zero."""
    angle_sq = jnp.sum(rotvec * rotvec, axis=-1, keepdims=True)
    tiny = angle_sq < 1e-12
    # Double `where` keeps the gradient finite at zero rotation, where |v| is not differentiable.
    angle = jnp.sqrt(jnp.where(tiny, 1.0, angle_sq))
    sin_half, cos_half = fastmath.sincos(0.5 * angle)
    half_sinc = jnp.where(tiny, 0.5 - angle_sq / 48.0, sin_half / jnp.where(tiny, 1.0, angle))
    w = jnp.where(tiny, 1.0 - angle_sq / 8.0, cos_half)
    return jnp.concatenate([rotvec * half_sinc, w], axis=-1)


def quat_from_small_rotvec(rotvec: jax.Array) -> jax.Array:
    """`quat_from_rotvec` for rotations of at most 2 pi [rad], trig-free (`sim.fastmath.half_angle_terms`)."""
    half_sinc, w = half_angle_terms(jnp.sum(rotvec * rotvec, axis=-1, keepdims=True))
    return jnp.concatenate([rotvec * half_sinc, w], axis=-1)


def rotate_body(quat: jax.Array, rotvec_body: jax.Array) -> jax.Array:
    """Compose `quat` with a body-frame rotation vector (|v| <= 2 pi) and re-normalise: q (x) Exp(v)."""
    q = quat_multiply(quat, quat_from_small_rotvec(rotvec_body))
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_matrix(q: jax.Array) -> jax.Array:
    """Body-to-world rotation matrix (..., 3, 3) of unit quaternions (..., 4)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, xw, yw, zw = x * y, x * z, y * z, x * w, y * w, z * w
    rows = [
        jnp.stack([1 - 2 * (yy + zz), 2 * (xy - zw), 2 * (xz + yw)], axis=-1),
        jnp.stack([2 * (xy + zw), 1 - 2 * (xx + zz), 2 * (yz - xw)], axis=-1),
        jnp.stack([2 * (xz - yw), 2 * (yz + xw), 1 - 2 * (xx + yy)], axis=-1),
    ]
    return jnp.stack(rows, axis=-2)


def matvec(mat: jax.Array, vec: jax.Array) -> jax.Array:
    """Batched mat @ vec for (..., n, m) and (..., m), written out as scalar products and sums.

    No reduction and no dot op: XLA fuses the whole product into the surrounding elementwise loop.
    """
    m = mat.shape[-1]
    rows = [sum(mat[..., i, j] * vec[..., j] for j in range(m)) for i in range(mat.shape[-2])]
    return jnp.stack(rows, axis=-1)


def matvec_t(mat: jax.Array, vec: jax.Array) -> jax.Array:
    """Batched mat^T @ vec (world-to-body when mat is body-to-world)."""
    n = mat.shape[-2]
    cols = [sum(mat[..., i, j] * vec[..., i] for i in range(n)) for j in range(mat.shape[-1])]
    return jnp.stack(cols, axis=-1)


def matmul_t(a: jax.Array, b: jax.Array) -> jax.Array:
    """Batched a^T @ b of (..., 3, 3) matrices, written out (tiny batched dots do not fuse on the CPU)."""
    rows = [jnp.stack([sum(a[..., k, i] * b[..., k, j] for k in range(3)) for j in range(3)], -1) for i in range(3)]
    return jnp.stack(rows, axis=-2)


def heading(x: jax.Array, y: jax.Array, z: jax.Array, w: jax.Array) -> jax.Array:
    """Yaw [rad] (extrinsic "xyz") of a quaternion given as its components, of any matching shapes."""
    return fastmath.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_to_euler(q: jax.Array) -> jax.Array:
    """Euler angles (roll, pitch, yaw) [rad] of scipy's extrinsic "xyz" sequence, (..., 4) -> (..., 3)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = fastmath.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = fastmath.asin(jnp.clip(2 * (w * y - x * z), -1.0, 1.0))
    return jnp.stack([roll, pitch, heading(x, y, z, w)], axis=-1)


def euler_to_matrix(rpy: jax.Array) -> jax.Array:
    """Rotation matrix Rz(yaw) Ry(pitch) Rx(roll) of extrinsic "xyz" Euler angles [rad]."""
    sines, cosines = fastmath.sincos(rpy)  # one vectorised pass over the three angles
    sr, sp, sy = sines[..., 0], sines[..., 1], sines[..., 2]
    cr, cp, cy = cosines[..., 0], cosines[..., 1], cosines[..., 2]
    rows = [
        jnp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        jnp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        jnp.stack([-sp, cp * sr, cp * cr], axis=-1),
    ]
    return jnp.stack(rows, axis=-2)


def matrix_to_euler(mat: jax.Array) -> jax.Array:
    """Extrinsic "xyz" Euler angles [rad] of rotation matrices (..., 3, 3)."""
    roll = fastmath.atan2(mat[..., 2, 1], mat[..., 2, 2])
    pitch = fastmath.asin(jnp.clip(-mat[..., 2, 0], -1.0, 1.0))
    yaw = fastmath.atan2(mat[..., 1, 0], mat[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)


def euler_sincos(mat: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(sin roll, cos roll, sin pitch, cos pitch) of the extrinsic "xyz" angles of `mat`, trig-free.

    From the last row of R = Rz Ry Rx, [-sp, cp sr, cp cr], with cp >= 0 (pitch in [-pi/2, pi/2]).
    The same numbers as sin and cos of `matrix_to_euler`'s angles, for a fraction of the cost on
    the CPU; at pitch = +-pi/2 (cp = 0, roll undefined) it returns roll = 0.
    """
    r20, r21, r22 = mat[..., 2, 0], mat[..., 2, 1], mat[..., 2, 2]
    cp_sq = r21 * r21 + r22 * r22
    level = cp_sq > 0
    safe_cp = jnp.sqrt(jnp.where(level, cp_sq, 1.0))  # double `where`: a finite gradient at cp = 0 too
    sr = jnp.where(level, r21 / safe_cp, 0.0)
    cr = jnp.where(level, r22 / safe_cp, 1.0)
    return sr, cr, jnp.clip(-r20, -1.0, 1.0), jnp.where(level, safe_cp, 0.0)


def _sincos(rpy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    return (*fastmath.sincos(rpy[..., 0]), *fastmath.sincos(rpy[..., 1]))


def euler_rates_from_sincos(sincos: tuple[jax.Array, ...], ang_vel: jax.Array) -> jax.Array:
    """`ang_vel_to_euler_rates` given (sin roll, cos roll, sin pitch, cos pitch) (see `euler_sincos`)."""
    sr, cr, sp, cp = sincos
    wx, wy, wz = ang_vel[..., 0], ang_vel[..., 1], ang_vel[..., 2]
    turn = (sr * wy + cr * wz) / cp
    return jnp.stack([wx + sp * turn, cr * wy - sr * wz, turn], axis=-1)


def ang_vel_to_euler_rates(rpy: jax.Array, ang_vel: jax.Array) -> jax.Array:
    """Euler-angle rates [rad/s] from body rates [rad/s]: rpy_dot = E^-1 w (singular at pitch +-pi/2)."""
    return euler_rates_from_sincos(_sincos(rpy), ang_vel)


def ang_acc_from_sincos(sincos: tuple[jax.Array, ...], rpy_dot: jax.Array, rpy_ddot: jax.Array) -> jax.Array:
    """`euler_accel_to_ang_acc` given (sin roll, cos roll, sin pitch, cos pitch) (see `euler_sincos`)."""
    sr, cr, sp, cp = sincos
    rd, pd, yd = rpy_dot[..., 0], rpy_dot[..., 1], rpy_dot[..., 2]
    rdd, pdd, ydd = rpy_ddot[..., 0], rpy_ddot[..., 1], rpy_ddot[..., 2]
    # E = [[1, 0, -sp], [0, cr, sr cp], [0, -sr, cr cp]] and its time derivative along (rd, pd).
    wx = rdd - sp * ydd - cp * pd * yd
    wy = cr * pdd + sr * cp * ydd - sr * rd * pd + (cr * rd * cp - sr * sp * pd) * yd
    wz = -sr * pdd + cr * cp * ydd - cr * rd * pd + (-sr * rd * cp - cr * sp * pd) * yd
    return jnp.stack([wx, wy, wz], axis=-1)


def euler_accel_to_ang_acc(rpy: jax.Array, rpy_dot: jax.Array, rpy_ddot: jax.Array) -> jax.Array:
    """Body angular acceleration [rad/s^2]: w_dot = E_dot rpy_dot + E rpy_ddot."""
    return ang_acc_from_sincos(_sincos(rpy), rpy_dot, rpy_ddot)
