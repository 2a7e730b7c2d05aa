"""Add a controller: a speed-limited position controller, registered in one line.

The Mellinger position law (`sim.control.state2attitude`) turns a far setpoint into a large force
and flies there as fast as its gains make it. This law is the usual cascade of a small drone's
flight stack instead: the position error, times `K_POS`, gives a velocity setpoint capped at
`V_MAX`; the velocity error, times `K_VEL`, plus the command's acceleration feed-forward gives the
desired acceleration; the tilt that points the thrust along it (at the commanded yaw) is the
attitude setpoint, the force's length the thrust [N]; an integral of the position error, kept in
the state stage's own memory `pos_err_i`, removes the steady-state error. It has the signature of
the law it replaces, so the state stage around it (rate, staging, memories and their resets) and
the Mellinger attitude loop and mixer below it are the built-in ones.

    python examples/control/speed_limited.py
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sim import Control, Sim
from sim.control import MellingerParams
from sim.controllers import ControllerModel, register_controller
from sim.models import in_hover

K_POS = 1.5  # position error -> velocity setpoint [1/s]
V_MAX = 0.5  # speed limit of the velocity setpoint [m/s]
K_VEL = 4.0  # velocity error -> acceleration [1/s]
K_I = 1.0  # integral of the position error -> velocity setpoint [1/s^2]
I_MAX = 0.5  # limit of that integral, per axis [m s]


def speed_limited(pos: jax.Array, quat: jax.Array, vel: jax.Array, cmd: jax.Array, pos_err_i: jax.Array, *,
                  params: MellingerParams, ctrl_freq: float) -> tuple[jax.Array, jax.Array]:  # fmt: skip
    """State command (..., 13) -> [roll, pitch, yaw rad, thrust N] (..., 4), the speed to the setpoint capped."""
    e_p = cmd[..., 0:3] - pos
    step = K_POS * e_p + K_I * pos_err_i
    norm = jnp.linalg.norm(step, axis=-1, keepdims=True)
    # The integral makes up for the controller's mass, which differs from the plant's (as in the
    # firmware); it only integrates while the speed limit does not bind (no wind-up on long flights).
    pos_err_i = jnp.where(norm < V_MAX, jnp.clip(pos_err_i + e_p / ctrl_freq, -I_MAX, I_MAX), pos_err_i)
    vel_des = cmd[..., 3:6] + step * jnp.minimum(1.0, V_MAX / jnp.maximum(norm, 1e-9))
    force = params.mass * (K_VEL * (vel_des - vel) + cmd[..., 6:9] - params.gravity)  # desired force, world [N]
    yaw = cmd[..., 9]
    cos_y, sin_y = jnp.cos(yaw), jnp.sin(yaw)
    # In the heading frame the body z axis of R = Rz(yaw) Ry(pitch) Rx(roll) is
    # (cos roll sin pitch, -sin roll, cos roll cos pitch); point it along the force.
    fwd = cos_y * force[..., 0] + sin_y * force[..., 1]
    left = -sin_y * force[..., 0] + cos_y * force[..., 1]
    pitch = jnp.arctan2(fwd, force[..., 2])
    roll = jnp.arctan2(-left, jnp.hypot(fwd, force[..., 2]))
    thrust = jnp.linalg.norm(force, axis=-1)
    return jnp.stack([roll, pitch, yaw, thrust], axis=-1), pos_err_i


register_controller(ControllerModel("speed_limited", Control.state, speed_limited))


def fly_to(controller: str | None, target: tuple[float, float, float] = (1.0, 0.0, 1.0),
           seconds: float = 5.0) -> tuple[np.ndarray, float]:  # fmt: skip
    """Fly from hover at (0, 0, 1) m to `target`; (final position [m], peak speed [m/s])."""
    sim = Sim(control=Control.state, controller=controller)
    data = in_hover(sim.data, sim.dynamics)  # rotors already at hover speed
    sim.data = data.replace(states=data.states.replace(pos=data.states.pos.at[..., 2].set(1.0)))
    cmd = np.zeros((1, 1, 13), np.float32)
    cmd[..., :3] = target
    peak = 0.0
    for _ in range(int(seconds * sim.control_freq)):
        sim.state_control(cmd)  # a command is staged for the controller's next tick
        sim.step(sim.freq // sim.control_freq)
        peak = max(peak, float(np.linalg.norm(sim.data.states.vel[0, 0])))
    pos = np.asarray(sim.data.states.pos[0, 0])
    sim.close()
    return pos, peak


def main() -> dict[str, tuple[np.ndarray, float]]:
    out = {}
    for name in (None, "speed_limited"):
        pos, peak = out[name or "mellinger"] = fly_to(name)
        print(f"{name or 'mellinger':>14}: at {np.round(pos, 3)} m after 5 s, peak speed {peak:.2f} m/s")
    return out


if __name__ == "__main__":
    main()
