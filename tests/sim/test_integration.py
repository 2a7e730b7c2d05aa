"""Integrators: convergence order against a fine reference, and quaternion norm over long runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from sim.dynamics import first_principles
from sim.integration import INTEGRATORS
from sim.params import make_params
from sim.state import make_state

T_END = 0.2  # s of simulated flight per convergence run
DTS = (1 / 250, 1 / 500, 1 / 1000)
#: Expected error ratio when dt halves, with the accepted band around it.
ORDER_RATIO = {"euler": (2.0, 1.8, 2.2), "symplectic_euler": (2.0, 1.8, 2.2), "rk4": (16.0, 13.0, 19.0)}


def tumbling_start():
    """A drone tumbling about all three axes under unequal, constant rotor speeds and a world torque."""
    dtype = jnp.zeros(()).dtype  # float64 inside jax.enable_x64
    params = make_params("cf2x_L250", "first_principles", 1, 1)
    state = make_state(1, 1, dtype)
    rpm = jnp.array([[[19000.0, 19400.0, 19100.0, 19300.0]]], dtype)
    state = state.replace(
        pos=state.pos.at[..., 2].set(1.0),
        vel=jnp.array([[[0.5, 0.2, -0.1]]]),
        ang_vel=jnp.array([[[3.0, -2.0, 1.0]]]),
        rotor_vel=rpm,
        torque=jnp.array([[[1e-5, -2e-5, 5e-6]]]),
    )
    return params, state, rpm


def rollout(integrator: str, dt: float, params, state, cmd):
    step = INTEGRATORS[integrator]

    def body(s, _):
        return step(s, lambda x: first_principles(x, cmd, params), dt), None

    out, _ = jax.lax.scan(body, state, length=int(round(T_END / dt)))
    return out


def state_error(a, b) -> float:
    return max(float(jnp.max(jnp.abs(getattr(a, k) - getattr(b, k)))) for k in ("pos", "quat", "vel", "ang_vel"))


@pytest.mark.parametrize("integrator", sorted(ORDER_RATIO))
def test_convergence_order(integrator):
    with jax.enable_x64(True):
        params, state, cmd = tumbling_start()
        ref = rollout("rk4", 1 / 32000, params, state, cmd)
        errors = [state_error(rollout(integrator, dt, params, state, cmd), ref) for dt in DTS]
    _, low, high = ORDER_RATIO[integrator]
    ratios = [errors[i] / errors[i + 1] for i in range(len(errors) - 1)]
    assert all(low < r < high for r in ratios), (errors, ratios)
    assert errors[-1] > 0


@pytest.mark.parametrize("integrator", sorted(INTEGRATORS))
def test_quaternion_norm_drift_after_1e5_steps(integrator):
    params, state, cmd = tumbling_start()
    state = state.replace(torque=jnp.zeros((1, 1, 3)))
    state = state.replace(ang_vel=jnp.array([[[8.0, -5.0, 3.0]]], jnp.float32))
    cmd = jnp.full_like(cmd, 19217.2, dtype=jnp.float32)  # balanced rotors: torque-free tumbling
    state = state.replace(rotor_vel=cmd)
    step = INTEGRATORS[integrator]

    @jax.jit
    def run(s):
        # Rotation only: the tumbling thrust would carry the drone far away over 200 s.
        def body(s, _):
            new = step(s, lambda x: first_principles(x, cmd, params), 1 / 500)
            return new.replace(pos=s.pos, vel=s.vel), jnp.linalg.norm(new.quat[0, 0])

        return jax.lax.scan(body, s, length=100_000)

    final, norms = run(state)
    assert float(jnp.max(jnp.abs(norms - 1.0))) < 1e-5
    assert bool(jnp.all(jnp.isfinite(final.ang_vel)))
    # The attitude did move: the test would pass trivially for a frozen quaternion.
    assert float(jnp.abs(final.quat[0, 0] - state.quat[0, 0]).max()) > 1e-2
