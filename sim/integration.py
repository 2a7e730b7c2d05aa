"""Integrators: advance the state by one time step with the commands held constant (MODELS.md 5)."""

from __future__ import annotations

from typing import Callable

import jax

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


def integrate_rk4(state: SimState, deriv_fn: DerivFn, dt: float) -> SimState:
    """Classic Runge-Kutta 4; the averaged stage body rate rotates the quaternion."""
    k1 = deriv_fn(state)
    k2 = deriv_fn(apply_deriv(state, k1, 0.5 * dt))
    k3 = deriv_fn(apply_deriv(state, k2, 0.5 * dt))
    k4 = deriv_fn(apply_deriv(state, k3, dt))
    avg = jax.tree.map(lambda a, b, c, d: (a + 2.0 * (b + c) + d) / 6.0, k1, k2, k3, k4)
    return apply_deriv(state, avg, dt)


INTEGRATORS: dict[Integrator, IntegrateFn] = {
    Integrator.euler: integrate_euler,
    Integrator.symplectic_euler: integrate_symplectic_euler,
    Integrator.rk4: integrate_rk4,
}

