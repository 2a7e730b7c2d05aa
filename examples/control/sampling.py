"""Sampling-based MPC: one drone tracks a Lissajous curve past two poles, planned by MPPI.

At every control step `sim.mpc.MPPI` rolls out `n_samples` attitude-command sequences through
the batched simulator in one jitted call (so_rpy dynamics, the fastest model), weighs them by
cost (tracking error, clearance from the poles) and applies the first command of their weighted
mean to the flying drone. The poles stand on the curve, so tracking it exactly means hitting
them. Prints JSON lines (progress, then a summary with the tracking error, the minimum distance
to an obstacle and the control rate) and saves a rerun recording.

    python examples/control/sampling.py [--samples 256] [--duration 8] [--device cpu|gpu]
        [--drone-file fitted.toml] [--rerun mpc.rrd]

`RERUN=off` skips the recording. With `--drone-file` (from `python -m sim.sysid`) the model the
controller plans with is the identified one.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from sim import Control, Sim
from sim.mpc import MPPI, OBSTACLE_BODY, MPPIConfig, Obstacles

PERIOD = 8.0  # one lap of the curve [s]
AMPLITUDE = np.array([1.0, 0.5, 0.0])  # x, y amplitude [m]
HEIGHT = 1.0  # flight height [m]
#: Two poles on the curve (at phase pi/4 and 5pi/4 of the x axis).
OBSTACLES = Obstacles(centers=np.array([[0.707, 0.5], [-0.707, -0.5]]), radii=np.array([0.08, 0.08]))


def lissajous(t: np.ndarray) -> np.ndarray:
    """Reference (..., 6): position [m] and velocity [m/s] at times t [s]; x at w, y at 2w."""
    w = 2 * np.pi / PERIOD
    t = np.asarray(t, np.float64)[..., None]
    phase = np.array([1.0, 2.0, 1.0]) * w * t
    pos = AMPLITUDE * np.sin(phase) + np.array([0.0, 0.0, HEIGHT])
    vel = AMPLITUDE * np.array([1.0, 2.0, 1.0]) * w * np.cos(phase)
    return np.concatenate([pos, vel], axis=-1)


def hover_error(duration: float, ctrl_freq: int) -> float:
    """RMS tracking error [m] of a drone that stays at the curve's start."""
    ref = lissajous(np.arange(1, int(duration * ctrl_freq) + 1) / ctrl_freq)
    return float(np.sqrt(np.mean(np.sum((ref[:, :3] - lissajous(0.0)[:3]) ** 2, -1))))


def _recording(path: str | None):
    if path is None or os.environ.get("RERUN", "").lower() == "off":
        return None
    import rerun as rr

    rec = rr.RecordingStream("crazyflow_mpc")
    rec.save(path)
    lap = lissajous(np.linspace(0.0, PERIOD, 200))[:, :3]
    rec.log("world_0/reference", rr.LineStrips3D([lap], colors=[[120, 120, 120]]), static=True)
    k = len(OBSTACLES.radii)
    rec.log(
        "world_0/obstacles",
        rr.Capsules3D(
            lengths=np.full(k, OBSTACLES.height), radii=OBSTACLES.radii,
            translations=np.concatenate([OBSTACLES.centers, np.zeros((k, 1))], axis=1), colors=[[204, 102, 26]],
        ),
        static=True,
    )  # fmt: skip
    return rec


def main(
    samples: int = 256, duration: float = 8.0, device: str = "cpu", drone_file: str | None = None,
    rerun_path: str | None = "sampling_mpc.rrd", seed: int = 0, quiet: bool = False,
) -> dict:  # fmt: skip
    """Fly the curve for `duration` seconds; return the summary printed last."""
    cfg = MPPIConfig(n_samples=samples)
    model = None
    if drone_file is not None:
        from sim.drone_file import make_sim

        model = make_sim(drone_file, n_worlds=samples, control=Control.attitude, attitude_freq=cfg.ctrl_freq,
                         device=device, devices=1)  # fmt: skip
    mpc = MPPI(cfg, OBSTACLES, device=device, model=model)
    plant = Sim(dynamics=mpc.model.dynamics, control=Control.attitude, attitude_freq=cfg.ctrl_freq, device=device)
    OBSTACLES.attach(plant)  # the poles in the MuJoCo scene: rendering and contacts
    s = plant.data.states
    plant.data = plant.data.replace(states=s.replace(pos=s.pos.at[0, 0].set(jnp.asarray(lissajous(0.0)[:3]))))
    rec = _recording(rerun_path)
    n_sub, dt = plant.freq // cfg.ctrl_freq, 1.0 / cfg.ctrl_freq
    key = jax.random.key(seed)
    errors, clearances, plan_times, touched, trail = [], [], [], False, []
    for i in range(int(duration * cfg.ctrl_freq)):
        t = i * dt
        reference = jnp.asarray(lissajous(t + dt * np.arange(1, cfg.horizon + 1)), jnp.float32)
        key, sub = jax.random.split(key)
        t0 = time.perf_counter()
        cmd, predicted = mpc(plant.data.states, reference, sub)
        cmd = jax.block_until_ready(cmd)
        if i > 0:  # the first call compiles
            plan_times.append(time.perf_counter() - t0)
        plant.attitude_control(cmd.reshape(1, 1, 4))
        plant.step(n_sub)
        pos = np.asarray(plant.data.states.pos[0, 0])
        errors.append(float(np.linalg.norm(pos - lissajous(t + dt)[:3])))
        clearances.append(float(np.min(OBSTACLES.distance(jnp.asarray(pos))) - cfg.drone_radius))
        touched |= bool(plant.contacts(OBSTACLE_BODY)[0])
        trail.append(pos)
        if rec is not None:
            _log_frame(rec, t + dt, pos, np.asarray(plant.data.states.quat[0, 0]), np.asarray(predicted), trail, errors)
        if not quiet and (i + 1) % (cfg.ctrl_freq // 2) == 0:
            print(json.dumps({"t": round(t + dt, 3), "tracking_error_m": round(errors[-1], 4),
                              "obstacle_clearance_m": round(clearances[-1], 4)}))  # fmt: skip
    plant.close()
    summary = {
        "samples": samples, "horizon": cfg.horizon, "ctrl_freq_hz": cfg.ctrl_freq, "device": str(mpc.model.device),
        "duration_s": duration, "rms_tracking_error_m": float(np.sqrt(np.mean(np.square(errors)))),
        "hover_rms_error_m": hover_error(duration, cfg.ctrl_freq),
        "min_obstacle_distance_m": min(clearances) + cfg.drone_radius,  # drone centre to obstacle surface
        "min_clearance_m": min(clearances), "touched_obstacle": touched,
        "control_rate_hz": float(1.0 / np.median(plan_times)) if plan_times else float("nan"),
    }  # fmt: skip
    print(json.dumps(summary))
    return summary


def _log_frame(rec, t, pos, quat, predicted, trail, errors) -> None:  # noqa: ANN001
    import rerun as rr

    rec.set_time("time", duration=t)
    rec.log("world_0/drone_0", rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=quat)))
    rec.log("world_0/drone_0/body", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.07, colors=[[31, 119, 180]]))
    rec.log("world_0/plan", rr.LineStrips3D([predicted], colors=[[44, 160, 44]]))
    rec.log("world_0/trail/drone_0", rr.LineStrips3D([np.asarray(trail)], colors=[[31, 119, 180]]))
    rec.log("world_0/tracking_error", rr.Scalars(errors[-1]))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=256, help="MPPI samples per control step")
    parser.add_argument("--duration", type=float, default=8.0, help="flight time [s]")
    parser.add_argument("--device", default="gpu" if jax.default_backend() == "gpu" else "cpu")
    parser.add_argument("--drone-file", help="identified model to plan with (python -m sim.sysid --out)")
    parser.add_argument("--rerun", default="sampling_mpc.rrd", help="recording path")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.samples, args.duration, args.device, args.drone_file, args.rerun, args.seed)
