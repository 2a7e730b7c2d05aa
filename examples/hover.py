"""Hover with state control: the built-in Mellinger controller holds a drone at a fixed point.

Run it with ``python examples/hover.py``; pass ``--render`` to watch it in the MuJoCo viewer.
"""

from __future__ import annotations

import argparse

import numpy as np

from sim import Control, Dynamics, Sim


def main(duration: float = 5.0, render: bool = False, fps: int = 60) -> np.ndarray:
    """Fly to (0.1, 0.1, 0.1) m and hold it for `duration` seconds; return the final position [m]."""
    sim = Sim(
        n_worlds=1,
        n_drones=1,
        dynamics=Dynamics.first_principles,
        control=Control.state,
        freq=500,
        state_freq=100,
        attitude_freq=500,
        device="cpu",
    )
    sim.reset()
    # The state command: [x, y, z, vx, vy, vz, ax, ay, az, yaw, roll_rate, pitch_rate, yaw_rate].
    cmd = np.zeros((sim.n_worlds, sim.n_drones, 13), dtype=np.float32)
    cmd[..., :3] = 0.1
    steps_per_tick = sim.freq // sim.control_freq  # sim steps between two controller ticks
    for i in range(int(duration * sim.control_freq)):
        sim.state_control(cmd)
        sim.step(steps_per_tick)
        if render and (i * fps) % sim.control_freq < fps:  # about `fps` frames per simulated second
            sim.render()
    pos = np.asarray(sim.data.states.pos[0, 0])
    print(f"position after {duration:.1f} s: {np.round(pos, 3)} m (target [0.1 0.1 0.1] m)")
    sim.close()
    return pos


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="simulated time [s]")
    parser.add_argument("--render", action="store_true", help="open the MuJoCo viewer")
    args = parser.parse_args()
    main(duration=args.duration, render=args.render)
