"""Shared helpers for the simulator tests: parameter tables and hand-built states."""

from __future__ import annotations

import jax.numpy as jnp
import pytest

from sim.params import drone_table, make_params
from sim.state import make_state

DRONES = ("cf2x_L250", "cf2x_P250", "cf2x_T350", "cf21B_500")
DYNAMICS = ("first_principles", "so_rpy", "so_rpy_rotor", "so_rpy_rotor_drag")
SO_RPY = DYNAMICS[1:]


def derived(drone: str, model: str | None = None) -> dict:
    """The `[drone.<name>.derived(.<model>)]` table of the shipped parameter file."""
    table = drone_table()["drone"][drone]["derived"]
    return table[model] if model else table


def hover_state(drone: str, dynamics: str, n_worlds: int = 1, n_drones: int = 1, z: float = 1.0):
    """(params, state, command) of a drone hovering at height z with the rotor state at equilibrium."""
    params = make_params(drone, dynamics, n_worlds, n_drones)
    state = make_state(n_worlds, n_drones, jnp.float32)
    state = state.replace(pos=state.pos.at[..., 2].set(z))
    if dynamics == "first_principles":
        rpm = derived(drone, dynamics)["hover_rpm"]
        cmd = jnp.full((n_worlds, n_drones, 4), rpm, jnp.float32)
        return params, state.replace(rotor_vel=cmd), cmd
    thrust = derived(drone, dynamics)["hover_cmd_thrust"]
    cmd = jnp.zeros((n_worlds, n_drones, 4), jnp.float32).at[..., 3].set(thrust)
    rotor = jnp.full((n_worlds, n_drones, 4), thrust if dynamics != "so_rpy" else 0.0, jnp.float32)
    return params, state.replace(rotor_vel=rotor), cmd


@pytest.fixture(params=DRONES)
def drone(request: pytest.FixtureRequest) -> str:
    return request.param
