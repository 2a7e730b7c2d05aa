"""sin, cos, atan2 and asin as polynomials after a range reduction, so that XLA vectorises them.

XLA's CPU backend evaluates `jnp.sin`, `jnp.cos`, `jnp.arctan2` and `jnp.arcsin` by calling the C
library once per value: on the project's 2-core CPU 4 to 10 ns per value, against 0.2 ns for a
multiply-add (BENCHMARKS.md, "Transcendentals"), which made them about half the cost of a so_rpy
step. Here each function is a range reduction, a Taylor polynomial evaluated by Horner's rule and
branch-free quadrant fixes with `jnp.where`: plain arithmetic that the compiler vectorises and
fuses into the step's loops. They agree with the `jnp` functions to a few float32 units in the
last place (tests/sim/test_fastmath.py) and follow them on NaN; the polynomial lengths follow the
dtype, so float64 runs get float64 accuracy. Gradients are those of the polynomials, which match
the true derivatives to the same accuracy.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# Cody-Waite split of pi/2: HI and MID have 12 significant bits, so k * HI and k * MID are exact in
# float32 for |k| < 4096 and x - k pi/2 keeps its accuracy for |x| up to about 6000 rad.
_HALF_PI_HI = math.ldexp(round(math.ldexp(math.pi / 2, 11)), -11)
_HALF_PI_MID = math.ldexp(round(math.ldexp(math.pi / 2 - _HALF_PI_HI, 23)), -23)
_HALF_PI_LO = math.pi / 2 - _HALF_PI_HI - _HALF_PI_MID
_TAN_PI_8 = math.sqrt(2.0) - 1.0


def _terms(dtype: np.dtype, float32_terms: int, float64_terms: int) -> int:
    return float64_terms if jnp.dtype(dtype).itemsize >= 8 else float32_terms


def _horner(coefs: list[float], x2: jax.Array) -> jax.Array:
    """sum_k coefs[k] x2^k."""
    out = jnp.full_like(x2, coefs[-1])
    for c in coefs[-2::-1]:
        out = out * x2 + c
    return out


def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin x, cos x) of angles x [rad], accurate for |x| up to about 6000."""
    x = jnp.asarray(x)
    k = jnp.floor(x * (2.0 / math.pi) + 0.5)  # nearest multiple of pi/2 (floor: Pallas' Triton lowering has no round)
    r = ((x - k * _HALF_PI_HI) - k * _HALF_PI_MID) - k * _HALF_PI_LO  # in [-pi/4, pi/4]
    r2 = r * r
    # Taylor terms through r^13 / r^14 (float32: first neglected term < 1e-10) or r^21 / r^22.
    n = _terms(x.dtype, 7, 11)
    sin_r = r * _horner([(-1) ** i / math.factorial(2 * i + 1) for i in range(n)], r2)
    cos_r = _horner([(-1) ** i / math.factorial(2 * i) for i in range(n)], r2)
    # Quadrant q = k mod 4 (NaN and inf give NaN in r, whatever q is): sin, cos of r + q pi/2.
    q = jnp.where(jnp.isfinite(k), k, 0.0).astype(jnp.int32) & 3
    odd = (q & 1) == 1
    sin_x = jnp.where(odd, cos_r, sin_r) * jnp.where((q & 2) == 2, -1.0, 1.0)
    cos_x = jnp.where(odd, sin_r, cos_r) * jnp.where(((q + 1) & 2) == 2, -1.0, 1.0)
    return sin_x.astype(x.dtype), cos_x.astype(x.dtype)


def sin(x: jax.Array) -> jax.Array:
    """Sin x [rad] (see `sincos`)."""
    return sincos(x)[0]


def cos(x: jax.Array) -> jax.Array:
    """Cos x [rad] (see `sincos`)."""
    return sincos(x)[1]


def atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """Angle of the point (x, y) [rad] in [-pi, pi], with `jnp.arctan2`'s signs of zero.

    Differs from `jnp.arctan2` only where both inputs are infinite (NaN here, +-pi/4 or +-3pi/4 there).
    """
    y, x = jnp.asarray(y), jnp.asarray(x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    big, small = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    nonzero = big > 0
    t = jnp.where(nonzero, small / jnp.where(nonzero, big, 1.0), small)  # in [0, 1]; double where for the gradient
    # atan t = pi/4 + atan((t - 1) / (t + 1)) moves t > tan(pi/8) into |u| <= tan(pi/8).
    upper = t > _TAN_PI_8
    u = jnp.where(upper, (t - 1.0) / (t + 1.0), t)
    n = _terms(u.dtype, 11, 22)  # first neglected term of the series: float32 < 2e-9, float64 < 1e-17
    a = u * _horner([(-1) ** i / (2 * i + 1) for i in range(n)], u * u) + jnp.where(upper, math.pi / 4, 0.0)
    a = jnp.where(ay > ax, math.pi / 2 - a, a)
    a = jnp.where(jnp.signbit(x), math.pi - a, a)
    return jnp.copysign(a, y).astype(jnp.result_type(y, x))


def asin(x: jax.Array) -> jax.Array:
    """Arcsin x [rad] for x in [-1, 1] (NaN outside, as `jnp.arcsin`)."""
    x = jnp.asarray(x)
    return atan2(x, jnp.sqrt((1.0 - x) * (1.0 + x)))


def half_angle_terms(angle_sq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin(a / 2) / a, cos(a / 2)) of a rotation angle a <= 2 pi [rad] from a^2 [rad^2].

    The exponential map of a rotation vector without a square root or a division, so smooth at
    a = 0. Accurate to float32 rounding (or float64, by dtype) up to a = 2 pi; beyond it the pair
    drifts from a unit quaternion (`sim.rotation.rotate_body` re-normalises).
    """
    y2 = 0.25 * jnp.asarray(angle_sq)
    n = _terms(y2.dtype, 9, 15)  # first neglected term at a = 2 pi: float32 < 1.5e-7, float64 < 3e-16
    half_sinc = 0.5 * _horner([(-1) ** i / math.factorial(2 * i + 1) for i in range(n)], y2)
    return half_sinc, _horner([(-1) ** i / math.factorial(2 * i) for i in range(n)], y2)
