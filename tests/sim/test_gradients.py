"""Gradients through the compiled step agree with central finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import Sim

N_STEPS = 10
FD_EPS = 1e-4  # relative step of the central differences (float64)
GRAD_RTOL = 1e-4


def loss_fn(control: str, dynamics: str, integrator: str):
    """(cost(cmd), cmd0) of reaching 1 m after N_STEPS steps, starting airborne at 0.5 m."""
    sim = Sim(
        control=control, dynamics=dynamics, integrator=integrator, attitude_freq=50 if control == "attitude" else 500
    )
    step = sim.build_step_fn()
    s = sim.data.states
    data = sim.data.replace(states=s.replace(pos=s.pos.at[..., 2].set(0.5), ang_vel=s.ang_vel.at[..., 0].set(0.3)))
    mode = sim.control.value

    def cost(cmd: jax.Array) -> jax.Array:
        ctrl = getattr(data.controls, mode)
        d = data.replace(controls=data.controls.replace(**{mode: ctrl.replace(staged_cmd=cmd)}))
        out = step(d, N_STEPS)
        return (
            (out.states.pos[0, 0, 2] - 1.0) ** 2 + jnp.sum(out.states.quat[0, 0, :3] ** 2) + jnp.sum(out.states.vel**2)
        )

    mass = float(sim.data.params.mass[0, 0, 0])
    if mode == "attitude":
        cmd0 = jnp.array([[[0.05, -0.04, 0.1, 1.05 * mass * 9.81]]])
    elif mode == "state":
        cmd0 = jnp.zeros((1, 1, 13)).at[..., 0:3].set(jnp.array([0.1, -0.1, 0.7]))
    else:
        cmd0 = jnp.array([[[19500.0, 19300.0, 19400.0, 19200.0]]])
    return cost, cmd0


@pytest.mark.parametrize(
    "control,dynamics,integrator",
    [
        ("attitude", "first_principles", "euler"),
        ("attitude", "so_rpy_rotor_drag", "rk4"),
        ("rotor_vel", "first_principles", "rk4"),
        ("state", "first_principles", "symplectic_euler"),
    ],
)
def test_gradient_matches_finite_differences(control, dynamics, integrator):
    with jax.enable_x64(True):
        cost, cmd0 = loss_fn(control, dynamics, integrator)
        grad = jax.jit(jax.grad(cost))(cmd0)
        assert grad.dtype == jnp.float64
        flat = np.asarray(cmd0).ravel()
        fd = np.zeros_like(flat)
        for i in range(flat.size):
            h = FD_EPS * max(abs(flat[i]), 1.0)
            e = np.zeros_like(flat)
            e[i] = h
            fd[i] = (
                cost(jnp.asarray(flat + e).reshape(cmd0.shape)) - cost(jnp.asarray(flat - e).reshape(cmd0.shape))
            ) / (2 * h)
    g = np.asarray(grad).ravel()
    assert np.all(np.isfinite(g)) and np.any(g != 0)
    np.testing.assert_allclose(g, fd, rtol=GRAD_RTOL, atol=GRAD_RTOL * np.abs(fd).max())


def test_gradient_is_finite_in_float32_from_rest():
    """From the default state (level, at rest, rotors off) the float32 gradient has no NaN."""
    sim = Sim(control="attitude")
    step = sim.build_step_fn()
    data = sim.data.replace(states=sim.data.states.replace(pos=sim.data.states.pos.at[..., 2].set(0.5)))

    def cost(cmd):
        d = data.replace(controls=data.controls.replace(attitude=data.controls.attitude.replace(staged_cmd=cmd)))
        return step(d, N_STEPS).states.pos[0, 0, 2]

    grad = jax.grad(cost)(jnp.array([[[0.0, 0.0, 0.0, 0.4]]]))
    assert bool(jnp.all(jnp.isfinite(grad)))
    assert float(grad[0, 0, 3]) > 0  # more thrust, higher
