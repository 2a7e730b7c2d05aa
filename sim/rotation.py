"""Quaternion helpers for the hot path; quaternions are scalar-last [qx, qy, qz, qw] throughout.

Conversions to and from Euler angles and matrices outside the step use
`jax.scipy.spatial.transform.Rotation`. The few operations the step needs on every drone at every
sub-step are written out here as plain elementwise arithmetic, because XLA fuses those into the
surrounding kernel, while `Rotation` normalises on construction and adds work the step does not need.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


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
    half_sinc = jnp.where(tiny, 0.5 - angle_sq / 48.0, jnp.sin(0.5 * angle) / jnp.where(tiny, 1.0, angle))
    w = jnp.where(tiny, 1.0 - angle_sq / 8.0, jnp.cos(0.5 * angle))
    return jnp.concatenate([rotvec * half_sinc, w], axis=-1)


def rotate_body(quat: jax.Array, rotvec_body: jax.Array) -> jax.Array:
    """Compose `quat` with a body-frame rotation vector and re-normalise: q (x) Exp(v)."""
    q = quat_multiply(quat, quat_from_rotvec(rotvec_body))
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


def quat_to_euler(q: jax.Array) -> jax.Array:
    """Euler angles (roll, pitch, yaw) [rad] of scipy's extrinsic "xyz" sequence, (..., 4) -> (..., 3)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw], axis=-1)


def euler_to_matrix(rpy: jax.Array) -> jax.Array:
    """Rotation matrix Rz(yaw) Ry(pitch) Rx(roll) of extrinsic "xyz" Euler angles [rad]."""
    cr, sr = jnp.cos(rpy[..., 0]), jnp.sin(rpy[..., 0])
    cp, sp = jnp.cos(rpy[..., 1]), jnp.sin(rpy[..., 1])
    cy, sy = jnp.cos(rpy[..., 2]), jnp.sin(rpy[..., 2])
    rows = [
        jnp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        jnp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        jnp.stack([-sp, cp * sr, cp * cr], axis=-1),
    ]
    return jnp.stack(rows, axis=-2)


def matrix_to_euler(mat: jax.Array) -> jax.Array:
    """Extrinsic "xyz" Euler angles [rad] of rotation matrices (..., 3, 3)."""
    roll = jnp.arctan2(mat[..., 2, 1], mat[..., 2, 2])
    pitch = jnp.arcsin(jnp.clip(-mat[..., 2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(mat[..., 1, 0], mat[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)


def ang_vel_to_euler_rates(rpy: jax.Array, ang_vel: jax.Array) -> jax.Array:
    """Euler-angle rates [rad/s] from body rates [rad/s]: rpy_dot = E^-1 w (singular at pitch +-pi/2)."""
    sr, cr = jnp.sin(rpy[..., 0]), jnp.cos(rpy[..., 0])
    cp, tp = jnp.cos(rpy[..., 1]), jnp.tan(rpy[..., 1])
    wx, wy, wz = ang_vel[..., 0], ang_vel[..., 1], ang_vel[..., 2]
    roll_dot = wx + tp * (sr * wy + cr * wz)
    pitch_dot = cr * wy - sr * wz
    yaw_dot = (sr * wy + cr * wz) / cp
    return jnp.stack([roll_dot, pitch_dot, yaw_dot], axis=-1)


def euler_accel_to_ang_acc(rpy: jax.Array, rpy_dot: jax.Array, rpy_ddot: jax.Array) -> jax.Array:
    """Body angular acceleration [rad/s^2]: w_dot = E_dot rpy_dot + E rpy_ddot."""
    sr, cr = jnp.sin(rpy[..., 0]), jnp.cos(rpy[..., 0])
    sp, cp = jnp.sin(rpy[..., 1]), jnp.cos(rpy[..., 1])
    rd, pd, yd = rpy_dot[..., 0], rpy_dot[..., 1], rpy_dot[..., 2]
    rdd, pdd, ydd = rpy_ddot[..., 0], rpy_ddot[..., 1], rpy_ddot[..., 2]
    # E = [[1, 0, -sp], [0, cr, sr cp], [0, -sr, cr cp]] and its time derivative along (rd, pd).
    wx = rdd - sp * ydd - cp * pd * yd
    wy = cr * pdd + sr * cp * ydd - sr * rd * pd + (cr * rd * cp - sr * sp * pd) * yd
    wz = -sr * pdd + cr * cp * ydd - cr * rd * pd + (-sr * rd * cp - cr * sp * pd) * yd
    return jnp.stack([wx, wy, wz], axis=-1)
