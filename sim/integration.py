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


def integrate_rk4(state: SimState, deriv_fn: DerivFn, dt: float, loop: bool = False) -> SimState:
    """Classic Runge-Kutta 4 on the vector states, Munthe-Kaas RK4 on the attitude.

    Each stage's body rate is mapped to the rate of the rotation vector that carries q to that
    stage (`_dexpinv`), and the weighted mean of those rates rotates q. Without that map, averaging
    body rates about changing axes drops the attitude, and with it the whole step, to second order.

    Stage i (0-3) evaluates f at x_i (x_0 = state), maps its body rate by dexpinv(c_i dt
    k_{i-1}.ang_vel) with c = (0, 1/2, 1/2, 1) (the identity for i = 0), adds it with weight
    (1, 2, 2, 1) / 6 and forms the next stage's point x_{i+1} = U(state, k_i, c_{i+1} dt). With
    `loop`, the four stages run as one `fori_loop`, so the program holds one copy of the dynamics
    instead of four (the fused GPU kernel: Triton compiles it several times faster); without, they
    are unrolled (XLA's CPU step runs that faster).
    """
    dtype = state.pos.dtype

    def stage(i: int | jax.Array, carry: tuple) -> tuple:
        x, prev, total = carry
        # 0/1 flags of the stage index, so that the loop body is one program for every stage; Python
        # numbers when unrolled, so that the step holds no arithmetic on them
        first, last, third = (float(i == j) if isinstance(i, int) else (i == j).astype(dtype) for j in (0, 3, 2))
        k = deriv_fn(x)
        h = dt * (0.5 - 0.5 * first + 0.5 * last)
        if not isinstance(h, float) or h != 0.0:  # dexpinv(0, w) = w
            k = k.replace(ang_vel=_dexpinv(h * prev.ang_vel, k.ang_vel))
        weight = 2.0 - first - last  # (1, 2, 2, 1), divided by 6 after the last stage
        total = (
            jax.tree.map(lambda v: weight * v, k)
            if total is None
            else jax.tree.map(lambda acc, v: acc + weight * v, total, k)
        )
        return apply_deriv(state, k, dt * (0.5 + 0.5 * third)), k, total

    if loop:
        zero = jax.tree.map(
            jnp.zeros_like, SimStateDeriv(state.vel, state.ang_vel, state.vel, state.ang_vel, state.rotor_vel)
        )
        carry = jax.lax.fori_loop(0, 4, stage, (state, zero, zero))
    else:
        carry = (state, None, None)
        for i in range(4):
            carry = stage(i, carry)
    return apply_deriv(state, jax.tree.map(lambda v: v / 6.0, carry[2]), dt)


INTEGRATORS: dict[Integrator, IntegrateFn] = {
    Integrator.euler: integrate_euler,
    Integrator.symplectic_euler: integrate_symplectic_euler,
    Integrator.rk4: integrate_rk4,
}
