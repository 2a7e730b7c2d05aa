"""The vectorised elementary functions agree with NumPy's float64 ones and follow jnp on edge cases."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import fastmath

RNG = np.random.default_rng(0)


def _max_error(got: jax.Array, want: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(got, np.float64) - want)))


@pytest.mark.parametrize("half_range", [1.0, 20.0, 6000.0])
def test_sincos_is_float32_accurate(half_range):
    x = RNG.uniform(-half_range, half_range, 100_000).astype(np.float32)
    sin, cos = fastmath.sincos(jnp.asarray(x))
    assert sin.dtype == cos.dtype == jnp.float32
    assert _max_error(sin, np.sin(x.astype(np.float64))) < 2e-7
    assert _max_error(cos, np.cos(x.astype(np.float64))) < 2e-7


def test_atan2_and_asin_are_float32_accurate():
    y, x = RNG.normal(size=(2, 100_000)).astype(np.float32)
    assert _max_error(fastmath.atan2(y, x), np.arctan2(y.astype(np.float64), x.astype(np.float64))) < 5e-7
    u = RNG.uniform(-1, 1, 100_000).astype(np.float32)
    assert _max_error(fastmath.asin(u), np.arcsin(u.astype(np.float64))) < 5e-7
    assert float(fastmath.asin(np.float32(1.0))) == pytest.approx(np.pi / 2, abs=2e-7)


def test_float64_inputs_get_float64_accuracy():
    with jax.enable_x64(True):
        x = jnp.asarray(RNG.uniform(-20, 20, 10_000))
        assert fastmath.sin(x).dtype == jnp.float64
        assert _max_error(fastmath.sin(x), np.sin(np.asarray(x))) < 1e-14
        assert _max_error(fastmath.cos(x), np.cos(np.asarray(x))) < 1e-14
        assert _max_error(fastmath.atan2(x, x[::-1]), np.arctan2(np.asarray(x), np.asarray(x)[::-1])) < 1e-14
        assert _max_error(fastmath.asin(x / 20), np.arcsin(np.asarray(x) / 20)) < 1e-14


SPECIAL = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan], np.float32)


@pytest.mark.parametrize("y", SPECIAL)
@pytest.mark.parametrize("x", SPECIAL)
def test_atan2_follows_jnp_on_zeros_signs_and_nan(y, x):
    got, want = float(fastmath.atan2(y, x)), float(jnp.arctan2(y, x))
    if np.isinf(x) and np.isinf(y):
        assert np.isnan(got)  # documented: jnp gives +-pi/4 or +-3pi/4
    elif np.isnan(want):
        assert np.isnan(got)
    else:
        assert got == pytest.approx(want, abs=2e-7) and np.signbit(got) == np.signbit(want)


@pytest.mark.parametrize("x", SPECIAL)
def test_sincos_follows_jnp_on_special_values(x):
    got = np.array(fastmath.sincos(x), np.float64)
    want = np.array([jnp.sin(x), jnp.cos(x)], np.float64)
    np.testing.assert_allclose(got, want, atol=2e-7, equal_nan=True)


def test_gradients_are_the_derivatives():
    x = jnp.linspace(-7.0, 7.0, 101)
    np.testing.assert_allclose(jax.vmap(jax.grad(fastmath.sin))(x), np.cos(np.asarray(x)), atol=1e-6)
    np.testing.assert_allclose(jax.vmap(jax.grad(fastmath.cos))(x), -np.sin(np.asarray(x)), atol=1e-6)
    y, xx = 0.5 * x + 0.1, 0.3 * x[::-1] - 0.2
    gy, gx = jax.vmap(jax.grad(fastmath.atan2, argnums=(0, 1)))(y, xx)
    r2 = np.asarray(y) ** 2 + np.asarray(xx) ** 2
    np.testing.assert_allclose(gy, np.asarray(xx) / r2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(gx, -np.asarray(y) / r2, rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(jax.grad(fastmath.atan2, argnums=(0, 1))(0.0, 0.0)))


@pytest.mark.parametrize("angle", [0.0, 1e-4, 0.05, 1.0, np.pi, 2 * np.pi])
def test_half_angle_terms_are_the_exponential_map(angle):
    half_sinc, cos_half = fastmath.half_angle_terms(jnp.float32(angle) ** 2)
    want_sinc = 0.5 if angle == 0 else np.sin(angle / 2) / angle
    assert float(half_sinc) == pytest.approx(want_sinc, abs=2e-7)
    assert float(cos_half) == pytest.approx(np.cos(angle / 2), abs=2e-7)
