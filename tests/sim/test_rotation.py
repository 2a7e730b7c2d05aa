"""The hand-written quaternion helpers agree with jax.scipy's Rotation (scalar-last, extrinsic xyz)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.spatial.transform import Rotation

from sim import rotation as rot

ATOL = 1e-5


def random_quats(n: int, seed: int = 0) -> jax.Array:
    q = jax.random.normal(jax.random.key(seed), (n, 4))
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def random_rpy(n: int, seed: int = 1) -> jax.Array:
    lim = jnp.array([np.pi, np.pi / 2 - 0.05, np.pi])
    return jax.random.uniform(jax.random.key(seed), (n, 3), minval=-lim, maxval=lim)


def test_quat_to_matrix_matches_rotation():
    q = random_quats(64)
    np.testing.assert_allclose(rot.quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=ATOL)


def test_quat_to_euler_matches_rotation():
    q = random_quats(64)
    expected = Rotation.from_quat(q).as_euler("xyz")
    np.testing.assert_allclose(rot.quat_to_euler(q), expected, atol=1e-4)


def test_euler_to_matrix_and_back_match_rotation():
    rpy = random_rpy(64)
    mat = rot.euler_to_matrix(rpy)
    np.testing.assert_allclose(mat, Rotation.from_euler("xyz", rpy).as_matrix(), atol=ATOL)
    np.testing.assert_allclose(rot.matrix_to_euler(mat), rpy, atol=1e-4)


def test_quat_multiply_is_rotation_composition():
    q, p = random_quats(32, 2), random_quats(32, 3)
    expected = (Rotation.from_quat(q) * Rotation.from_quat(p)).as_matrix()
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_multiply(q, p)), expected, atol=ATOL)


@pytest.mark.parametrize("scale", [1.0, 1e-4, 0.0])
def test_quat_from_rotvec_matches_rotation(scale):
    v = scale * jax.random.normal(jax.random.key(4), (32, 3))
    expected = Rotation.from_rotvec(v).as_matrix()
    q = rot.quat_from_rotvec(v)
    np.testing.assert_allclose(jnp.linalg.norm(q, axis=-1), 1.0, atol=ATOL)
    np.testing.assert_allclose(rot.quat_to_matrix(q), expected, atol=ATOL)


def test_rotate_body_applies_the_rotation_in_the_body_frame():
    q, v = random_quats(16, 5), 0.3 * jax.random.normal(jax.random.key(6), (16, 3))
    expected = (Rotation.from_quat(q) * Rotation.from_rotvec(v)).as_matrix()
    np.testing.assert_allclose(rot.quat_to_matrix(rot.rotate_body(q, v)), expected, atol=ATOL)


def test_quat_from_rotvec_gradient_is_finite_at_zero():
    grad = jax.jacobian(rot.quat_from_rotvec)(jnp.zeros(3))
    assert jnp.all(jnp.isfinite(grad))
    np.testing.assert_allclose(grad[:3], 0.5 * jnp.eye(3), atol=1e-6)


def test_matvec_and_transpose():
    mat, vec = rot.quat_to_matrix(random_quats(8)), jax.random.normal(jax.random.key(7), (8, 3))
    np.testing.assert_allclose(rot.matvec(mat, vec), jnp.einsum("nij,nj->ni", mat, vec), atol=ATOL)
    np.testing.assert_allclose(rot.matvec_t(mat, vec), jnp.einsum("nji,nj->ni", mat, vec), atol=ATOL)


def euler_rates_matrix(rpy: jax.Array) -> jax.Array:
    """E of MODELS.md section 1: body rates w = E rpy_dot."""
    r, p = rpy[0], rpy[1]
    return jnp.array(
        [[1, 0, -jnp.sin(p)], [0, jnp.cos(r), jnp.sin(r) * jnp.cos(p)], [0, -jnp.sin(r), jnp.cos(r) * jnp.cos(p)]]
    )


def test_euler_rates_invert_the_body_rate_map():
    rpy = random_rpy(16)
    rpy_dot = jax.random.normal(jax.random.key(8), (16, 3))
    w = jax.vmap(lambda a, b: euler_rates_matrix(a) @ b)(rpy, rpy_dot)
    np.testing.assert_allclose(rot.ang_vel_to_euler_rates(rpy, w), rpy_dot, rtol=1e-4, atol=1e-4)


def test_euler_rates_are_those_of_the_rotation():
    """Body rates from Euler-angle rates agree with R^T dR/dt of the matrix of the angles."""
    rpy, rpy_dot = random_rpy(1)[0], jnp.array([0.3, -0.7, 1.1])
    mat, mat_dot = jax.jvp(rot.euler_to_matrix, (rpy,), (rpy_dot,))
    skew = mat.T @ mat_dot
    w = jnp.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    np.testing.assert_allclose(euler_rates_matrix(rpy) @ rpy_dot, w, atol=1e-5)
    np.testing.assert_allclose(rot.ang_vel_to_euler_rates(rpy, w), rpy_dot, atol=1e-4)


def test_euler_accel_is_the_time_derivative_of_the_body_rate():
    rpy, rpy_dot, rpy_ddot = jnp.array([0.2, -0.4, 1.0]), jnp.array([0.5, -0.3, 0.8]), jnp.array([2.0, 1.0, -3.0])
    body_rate = lambda a, b: euler_rates_matrix(a) @ b  # noqa: E731
    _, w_dot = jax.jvp(body_rate, (rpy, rpy_dot), (rpy_dot, rpy_ddot))
    np.testing.assert_allclose(rot.euler_accel_to_ang_acc(rpy, rpy_dot, rpy_ddot), w_dot, atol=1e-5)


def test_euler_sincos_are_the_sines_and_cosines_of_the_angles():
    q = random_quats(256, 11)
    sincos = rot.euler_sincos(rot.quat_to_matrix(q))
    # Reference in float64 from the quaternion (normalised again in float64), with pitch from atan2
    # (asin is ill-conditioned near +-pi/2): roll = atan2(R21, R22), pitch = atan2(-R20, |(R21, R22)|).
    q64 = np.asarray(q, np.float64)
    x, y, z, w = (q64 / np.linalg.norm(q64, axis=-1, keepdims=True)).T
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (w * x + y * z), 1 - 2 * (x * x + y * y)
    roll, pitch = np.arctan2(r21, r22), np.arctan2(-r20, np.hypot(r21, r22))
    # Near gimbal lock roll itself is ill-conditioned in float32 (R21 and R22 -> 0): the float32
    # rounding of R21 and R22 (~1e-7) is amplified by 1 / cos(pitch).
    tol = 1e-6 + 2e-7 / np.cos(pitch)
    for got, want in zip(sincos, (np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)), strict=True):
        assert np.all(np.abs(np.asarray(got, np.float64) - want) <= tol)


def test_euler_sincos_at_gimbal_lock_is_finite_with_a_finite_gradient():
    pitched = rot.euler_to_matrix(jnp.array([0.0, np.pi / 2, 0.3]))
    exact = pitched.at[2].set(jnp.array([-1.0, 0.0, 0.0]))  # cp exactly 0
    assert all(jnp.isfinite(x) for x in rot.euler_sincos(exact))
    grad = jax.grad(lambda m: sum(rot.euler_sincos(m)))(exact)
    assert jnp.all(jnp.isfinite(grad))


@pytest.mark.parametrize("angle", [0.0, 1e-4, 0.05, 1.0, np.pi, 2 * np.pi])
def test_small_rotvec_series_matches_the_exact_quaternion(angle):
    axis = jax.random.normal(jax.random.key(12), (32, 3))
    v = angle * axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    np.testing.assert_allclose(rot.quat_from_small_rotvec(v), rot.quat_from_rotvec(v), atol=1e-6)


def test_small_rotvec_series_is_exact_in_float64():
    with jax.enable_x64(True):
        v = jnp.array([[0.02, -0.01, 0.03], [0.3, 0.2, -0.1]], jnp.float64)
        np.testing.assert_allclose(rot.quat_from_small_rotvec(v), rot.quat_from_rotvec(v), rtol=0, atol=1e-15)
