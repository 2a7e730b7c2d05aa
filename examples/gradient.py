"""Gradient descent through the simulator: tune a thrust command so the drone rises to 1 m.

The step function returned by `Sim.build_step_fn` is pure, so `jax.grad` differentiates a cost
through `n_steps` sim steps with respect to the staged attitude command.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from sim import Control, Dynamics, Sim, SimData
from sim.params import rpm_for_thrust


def main(iterations: int = 10, learning_rate: float = 0.05, n_steps: int = 100) -> tuple[jax.Array, float]:
    """Run `iterations` gradient steps on the command; return it and the final cost."""
    sim = Sim(control=Control.attitude, dynamics=Dynamics.first_principles, attitude_freq=50)
    sim_step = sim.build_step_fn()
    # On the floor the floor clip zeroes the velocity and with it every gradient, so start in the
    # air (removing "clip_floor" from sim.step_pipeline would work too).
    # The rotors start at the hover speed, so that thrust commands act within the short horizon.
    states = sim.data.states
    hover_rpm = rpm_for_thrust(sim.data.params.thrust_coef, sim.data.params.mass * 9.81 / 4)
    states = states.replace(
        pos=states.pos.at[..., 2].set(0.5), rotor_vel=jnp.broadcast_to(hover_rpm, states.rotor_vel.shape)
    )
    sim.data = sim.data.replace(states=states)

    def cost(cmd: jax.Array, data: SimData) -> jax.Array:
        controls = data.controls.replace(attitude=data.controls.attitude.replace(staged_cmd=cmd))
        data = sim_step(data.replace(controls=controls), n_steps)
        return (data.states.pos[0, 0, 2] - 1.0) ** 2  # squared distance to 1 m height

    cost_grad = jax.jit(jax.value_and_grad(cost))
    cmd = jnp.zeros((1, 1, 4), dtype=jnp.float32).at[..., 3].set(sim.data.params.mass[0, 0, 0] * 9.81 * 1.05)
    print(f"initial command {cmd.ravel()}, cost {float(cost(cmd, sim.data)):.6f}")
    jax.block_until_ready(cost_grad(cmd, sim.data))  # compile before timing

    t0 = time.perf_counter()
    grad = jnp.zeros_like(cmd)
    for i in range(iterations):
        value, grad = cost_grad(cmd, sim.data)
        cmd = cmd - learning_rate * grad
        print(f"iteration {i}: cost {float(value):.5f}, thrust {float(cmd[0, 0, 3]):.4f} N")
    jax.block_until_ready(cmd)
    elapsed = time.perf_counter() - t0
    final = float(cost(cmd, sim.data))
    print(f"final command {cmd.ravel()}, cost {final:.6f}, last gradient {grad.ravel()}")
    print(f"{iterations} gradient steps in {elapsed:.2e} s ({elapsed / max(iterations, 1):.2e} s each)")
    sim.close()
    return cmd, final


if __name__ == "__main__":
    main()
