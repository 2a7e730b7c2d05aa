"""Add a dynamics model: first principles plus ground effect, registered in one line.

Near the floor a rotor's wake is blocked and its thrust rises. Cheeseman and Bennett's classic
image-vortex estimate ("The effect of the ground on a helicopter rotor in forward flight", ARC R&M
3021, 1955) gives, for a rotor of radius R at height z,

    T_ige / T_oge = 1 / (1 - (R / 4z)^2),

which tends to 1 far from the floor. The model below is first principles (`sim.dynamics`) with its
collective thrust scaled by that gain (z clamped to R, where the estimate stops holding). It is an
array function like the built-in models: the XLA step runs it as it is, the fused GPU kernel runs
its per-component form (`sim.lanes.lane_form`, derived from the same function), and `jax.grad`
flows through it.

    python examples/dynamics/ground_effect.py
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sim import Control, Sim
from sim.dynamics import first_principles, rotor_thrusts
from sim.models import DynamicsModel, register_dynamics
from sim.params import SimParams
from sim.rotation import quat_to_matrix
from sim.state import SimState, SimStateDeriv

PROP_RADIUS = 0.0225  # Crazyflie 2.x propeller radius [m] (45 mm propellers)


def ground_effect(s: SimState, rotor_cmd: jax.Array, p: SimParams) -> SimStateDeriv:
    """First principles with the Cheeseman-Bennett ground-effect thrust gain."""
    d = first_principles(s, rotor_cmd, p)
    z = jnp.maximum(s.pos[..., 2:3], PROP_RADIUS)
    ratio = PROP_RADIUS / (4.0 * z)
    thrust = jnp.sum(rotor_thrusts(p, s.rotor_vel), axis=-1, keepdims=True)
    extra = (1.0 / (1.0 - ratio * ratio) - 1.0) * thrust / p.mass
    z_body = quat_to_matrix(s.quat)[..., :, 2]
    return d.replace(acc=d.acc + extra * z_body)


register_dynamics(DynamicsModel("ground_effect", ground_effect, Control.rotor_vel, "first_principles"))


def hover_height(dynamics: str, start_z: float = 0.02, seconds: float = 1.0) -> float:
    """Height [m] after `seconds` of the attitude command that hovers out of ground effect."""
    sim = Sim(dynamics=dynamics, control=Control.attitude)
    s = sim.data.states
    sim.data = sim.data.replace(states=s.replace(pos=s.pos.at[..., 2].set(start_z)))
    weight = float(sim.data.params.mass[0, 0, 0]) * 9.81
    sim.attitude_control(np.array([[[0.0, 0.0, 0.0, weight]]], np.float32))
    sim.step(int(seconds * sim.freq))
    return float(sim.data.states.pos[0, 0, 2])


def main() -> dict[str, float]:
    heights = {name: hover_height(name) for name in ("first_principles", "ground_effect")}
    for name, z in heights.items():
        print(f"{name:>16}: z = {z:.3f} m after 1 s at hover thrust, starting 2 cm above the floor")
    return heights


if __name__ == "__main__":
    main()
