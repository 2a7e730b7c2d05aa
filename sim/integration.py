"""Integrators: advance the state by one time step with the commands held constant (MODELS.md 5)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from sim.config import Integrator
from sim.rotation import rotate_body
from sim.state import SimState, SimStateDeriv

DerivFn = Callable[[SimState], SimStateDeriv]
IntegrateFn = Callable[[SimState, DerivFn, float], SimState]


def apply_deriv(state: SimState, deriv: SimStateDeriv, dt: float | jax.Array) -> SimState:
    """U(x, d, h): translate, rotate by the body rotation vector h * d.ang_vel, re-normalise."""
    return state.replace(
        pos=state.pos + dt * deriv.vel,
        quat=rotate_body(state.quat, dt * deriv.ang_vel),
        vel=state.vel + dt * deriv.acc,
        ang_vel=state.ang_vel + dt * deriv.ang_acc,
        rotor_vel=state.rotor_vel + dt * deriv.rotor_acc,
    )


def integrate_euler(state: SimState, deriv_fn: DerivFn, dt: float) -> SimState:
    """Explicit Euler: x+ = U(x, f(x), dt)."""
    return apply_deriv(state, deriv_fn(state), dt)


def integrate_symplectic_euler(state: SimState, deriv_fn: DerivFn, dt: float) -> SimState:
    """Semi-implicit Euler: velocities first, then position and attitude with the new velocities."""
    d = deriv_fn(state)
    vel = state.vel + dt * d.acc
    ang_vel = state.ang_vel + dt * d.ang_acc
    return state.replace(
        pos=state.pos + dt * vel,
        quat=rotate_body(state.quat, dt * ang_vel),
        vel=vel,
        ang_vel=ang_vel,
        rotor_vel=state.rotor_vel + dt * d.rotor_acc,
    )


def _dexpinv(rotvec: jax.Array, ang_vel: jax.Array) -> jax.Array:
    """Rate of the body rotation vector `rotvec` under body rate `ang_vel`, to second order in rotvec."""
    c = jnp.cross(rotvec, ang_vel)
    return ang_vel + 0.5 * c + jnp.cross(rotvec, c) / 12.0


def integrate_rk4(state: SimState, deriv_fn: DerivFn, dt: float) -> SimState:
    """Classic Runge-Kutta 4 on the vector states, Munthe-Kaas RK4 on the attitude.

    Each stage's body rate is mapped to the rate of the rotation vector that carries q to that
    stage (`_dexpinv`), and the weighted mean of those rates rotates q. Without that map, averaging
    body rates about changing axes drops the attitude, and with it the whole step, to second order.
    """
    k1 = deriv_fn(state)
    k2 = deriv_fn(apply_deriv(state, k1, 0.5 * dt))
    k2 = k2.replace(ang_vel=_dexpinv(0.5 * dt * k1.ang_vel, k2.ang_vel))
    k3 = deriv_fn(apply_deriv(state, k2, 0.5 * dt))
    k3 = k3.replace(ang_vel=_dexpinv(0.5 * dt * k2.ang_vel, k3.ang_vel))
    k4 = deriv_fn(apply_deriv(state, k3, dt))
    k4 = k4.replace(ang_vel=_dexpinv(dt * k3.ang_vel, k4.ang_vel))
    avg = jax.tree.map(lambda a, b, c, d: (a + 2.0 * (b + c) + d) / 6.0, k1, k2, k3, k4)
    return apply_deriv(state, avg, dt)


INTEGRATORS: dict[Integrator, IntegrateFn] = {
    Integrator.euler: integrate_euler,
    Integrator.symplectic_euler: integrate_symplectic_euler,
    Integrator.rk4: integrate_rk4,
}
