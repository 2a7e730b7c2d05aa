"""Attitude control with a hand-written position controller.

The sim's attitude mode takes [roll, pitch, yaw, collective thrust]: what an RL policy would
output. Here a small PD law in NumPy plays the policy and flies an upward spiral, with the
yaw turning along.
"""

from __future__ import annotations

import argparse

import numpy as np

from sim import Control, Sim

KP = np.array([0.4, 0.4, 1.25])  # position gain [N/m]
KD = np.array([0.2, 0.2, 0.4])  # velocity gain [N/(m/s)]
GRAVITY = 9.81  # [m/s^2]


def quat_to_z_axis(quat: np.ndarray) -> np.ndarray:
    """Body z axis in the world frame of a scalar-last quaternion [qx, qy, qz, qw]."""
    x, y, z, w = quat
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def spiral(t: float, start: np.ndarray) -> tuple[np.ndarray, float]:
    """Reference position [m] and yaw [rad] at time t: a unit circle climbing at 0.2 m/s."""
    pos = np.array([start[0] + np.cos(t) - 1.0, start[1] + np.sin(t), 0.2 * t])
    return pos, t


def attitude_command(t: float, pos: np.ndarray, vel: np.ndarray, quat: np.ndarray, start: np.ndarray, mass: float):
    """[roll, pitch, yaw rad, thrust N] that steers the drone along the spiral."""
    pos_des, yaw_des = spiral(t, start)
    force = KP * (pos_des - pos) + KD * (0.0 - vel)  # desired force, world frame [N]
    force[2] += mass * GRAVITY
    thrust = float(force @ quat_to_z_axis(quat))  # the part of the force the rotors can give now
    # Desired attitude: body z along the force, body x as close to the heading yaw_des as it allows.
    z_des = force / np.linalg.norm(force)
    heading = np.array([np.cos(yaw_des), np.sin(yaw_des), 0.0])
    y_des = np.cross(z_des, heading)
    y_des /= np.linalg.norm(y_des)
    x_des = np.cross(y_des, z_des)
    rot = np.stack([x_des, y_des, z_des], axis=1)
    # Extrinsic "xyz" Euler angles of rot, the convention of the attitude command.
    roll = np.arctan2(rot[2, 1], rot[2, 2])
    pitch = np.arcsin(np.clip(-rot[2, 0], -1.0, 1.0))
    yaw = np.arctan2(rot[1, 0], rot[0, 0])
    return np.array([roll, pitch, yaw, thrust], dtype=np.float32)


def main(duration: float = 6.5, render: bool = False, fps: int = 60) -> np.ndarray:
    """Fly the spiral for `duration` seconds; return the final position [m]."""
    sim = Sim(control=Control.attitude)
    sim.reset()
    cmd = np.zeros((sim.n_worlds, sim.n_drones, 4), dtype=np.float32)
    start = np.asarray(sim.data.states.pos[0, 0])
    mass = float(sim.data.params.mass[0, 0, 0])
    for i in range(int(duration * sim.control_freq)):
        s = sim.data.states
        t = i / sim.control_freq
        cmd[0, 0] = attitude_command(
            t, np.asarray(s.pos[0, 0]), np.asarray(s.vel[0, 0]), np.asarray(s.quat[0, 0]), start, mass
        )
        sim.attitude_control(cmd)
        sim.step(sim.freq // sim.control_freq)
        if render and (i * fps) % sim.control_freq < fps:
            sim.render()
    pos = np.asarray(sim.data.states.pos[0, 0])
    target, _ = spiral(duration, start)
    print(f"position after {duration:.1f} s: {np.round(pos, 3)} m, reference {np.round(target, 3)} m")
    sim.close()
    return pos


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=6.5, help="simulated time [s]")
    parser.add_argument("--render", action="store_true", help="open the MuJoCo viewer")
    args = parser.parse_args()
    main(duration=args.duration, render=args.render)
