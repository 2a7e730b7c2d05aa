"""Synthetic flight logs with known parameters: the validation of `sim.sysid.fit`.

A drone with perturbed parameters flies random waypoints under the sim's own state controller
(Mellinger, position loop at 100 Hz, attitude loop at 500 Hz, like the Crazyflie firmware); the
log records its state with sensor noise and the command its model took, at a Crazyflie rate.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import Control, Dynamics
from sim.drone_file import DroneFile, make_sim
from sim.params import FIELD_SOURCES, params_from_table, rpm_for_thrust
from sim.rotation import quat_from_rotvec, quat_multiply
from sim.stages import StageFn
from sim.state import SimData
from sim.sysid.fit import ADDITIVE_FIELDS, FIT_FIELDS
from sim.sysid.log import FlightLog, make_log


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the logged signals' white noise."""

    pos: float = 5e-4  # [m], motion capture
    vel: float = 0.01  # [m/s], state estimate
    att: float = 0.003  # [rad], rotation about a random axis (motion capture, ~0.2 deg)
    gyro: float = 0.005  # [rad/s], a BMI088-class gyro at 100 Hz bandwidth


def perturb(drone: DroneFile, rel: float = 0.2, seed: int = 0) -> DroneFile:
    """`drone` with each fitted entry scaled by a factor uniform in [1 - rel, 1 + rel].

    The additive `thrust_offset` moves by up to `rel / 10` of the hover thrust instead.
    """
    rng = np.random.default_rng(seed)
    base = params_from_table(drone.table, 1, 1)
    hover = float(base.mass[0, 0, 0]) * float(-base.gravity[0, 0, 2])
    table = dict(drone.table)
    for field in FIT_FIELDS[drone.dynamics]:
        key = FIELD_SOURCES[field]
        value = np.asarray(table[key], np.float64)
        if field in ADDITIVE_FIELDS:
            value = value + rng.uniform(-rel, rel, value.shape) * hover / 10
        else:
            value = value * rng.uniform(1 - rel, 1 + rel, value.shape)
        table[key] = value.tolist() if value.ndim else float(value)
    return dataclasses.replace(drone, name=f"{drone.name}_perturbed", table=table)


#: Time between the attitude kicks of `fly` [s].
KICK_PERIOD = 0.15


def _kick_stage(kicks: np.ndarray, period: int, state_period: int) -> StageFn:
    """Stage adding `kicks[steps // period]` (n, 4) to the attitude setpoint the position loop wrote."""
    table = jnp.asarray(kicks, jnp.float32)

    def kick_stage(data: SimData) -> SimData:
        att = data.controls.attitude
        k = jnp.minimum(data.core.steps[0, 0] // period, len(kicks) - 1)
        due = data.core.steps[0, 0] % state_period == 0  # once per position-loop tick, right after it wrote
        staged = jnp.where(due, att.staged_cmd + table[k], att.staged_cmd)
        return data.replace(controls=data.controls.replace(attitude=att.replace(staged_cmd=staged)))

    return kick_stage


def waypoints(duration: float, hold: float, seed: int) -> np.ndarray:
    """(n, 4) random [x, y, z m, yaw rad] waypoints, one per `hold` seconds, the first at the start."""
    rng = np.random.default_rng(seed)
    n = int(np.ceil(duration / hold)) + 2
    xyz = rng.uniform([-0.6, -0.6, 0.7, -1.0], [0.6, 0.6, 1.3, 1.0], (n, 4))
    xyz[0] = [0.0, 0.0, 1.0, 0.0]
    return xyz


def reference(t: np.ndarray, points: np.ndarray, hold: float) -> np.ndarray:
    """(len(t), 13) state commands gliding between `points` (cosine blend, with its velocity and acceleration)."""
    i = (t // hold).astype(int)
    tau = (t - i * hold) / hold
    delta = points[i + 1] - points[i]
    blend, rate, acc = (
        (1 - np.cos(np.pi * tau)) / 2,
        np.pi / (2 * hold) * np.sin(np.pi * tau),
        (np.pi**2 / (2 * hold**2) * np.cos(np.pi * tau)),
    )
    cmd = np.zeros((len(t), 13))
    cmd[:, :3] = points[i, :3] + delta[:, :3] * blend[:, None]
    cmd[:, 3:6] = delta[:, :3] * rate[:, None]
    cmd[:, 6:9] = delta[:, :3] * acc[:, None]
    cmd[:, 9] = points[i, 3] + delta[:, 3] * blend
    cmd[:, 12] = delta[:, 3] * rate  # yaw rate feed-forward [rad/s]
    return cmd


def fly(
    drone: DroneFile, duration: float = 30.0, log_freq: int = 100, hold: float = 1.5, kick: float = 0.1,
    noise: SensorNoise | None = None, seed: int = 0,
) -> FlightLog:  # fmt: skip
    """Fly `drone` along random waypoints from hover at (0, 0, 1) m and return the noisy log.

    Args:
        drone: the model that flies (its parameters are the ones a fit should recover).
        duration: logged flight time [s].
        log_freq: log rate [Hz]; must divide the sim rate, 500 Hz.
        hold: time at each waypoint before the next [s].
        kick: largest random roll and pitch step [rad] added to the attitude setpoint of the
            position loop, a new one every `KICK_PERIOD`: they excite the attitude dynamics at
            their own time scale, which a smooth glide barely does (identification flights fly
            such doublets on purpose).
        noise: sensor noise (default `SensorNoise()`); `SensorNoise(0, 0, 0, 0)` for none.
        seed: seed of the waypoints and of the noise.
    """
    noise = noise or SensorNoise()
    sim = make_sim(drone, control=Control.state, freq=500, state_freq=100, attitude_freq=500, devices=1)
    if sim.freq % log_freq:
        raise ValueError(f"log_freq={log_freq} Hz must divide the sim rate {sim.freq} Hz")
    n_sub, n = sim.freq // log_freq, int(round(duration * log_freq))
    data = _hover_start(sim)
    t = np.arange(n) / log_freq
    state_cmd = reference(t, waypoints(duration, hold, seed), hold)
    kicks = np.zeros((int(duration / KICK_PERIOD) + 1, 4))
    kicks[:, :2] = np.random.default_rng(seed + 2).uniform(-kick, kick, (len(kicks), 2))
    stages = dict(sim.step_pipeline)
    kick_stage = _kick_stage(kicks, round(KICK_PERIOD * sim.freq), sim.freq // sim.state_freq)
    sim.step_pipeline = {"state_control": stages.pop("state_control"), "kick": kick_stage, **stages}
    step = sim.build_step_fn()
    model_input = "rotor_vel" if drone.dynamics == Dynamics.first_principles else "attitude"

    def body(d, cmd):  # noqa: ANN001, ANN202
        s = d.states
        ctrl = d.controls.state.replace(staged_cmd=jnp.broadcast_to(cmd, d.controls.state.staged_cmd.shape))
        d = step(d.replace(controls=d.controls.replace(state=ctrl)), n_sub)
        applied = getattr(d.controls, model_input).cmd  # the command held over this sample
        return d, (s.pos[0, 0], s.quat[0, 0], s.vel[0, 0], s.ang_vel[0, 0], applied[0, 0])

    run = jax.jit(lambda d, c: jax.lax.scan(body, d, c)[1])
    pos, quat, vel, ang_vel, cmd = (np.asarray(a, np.float64) for a in run(data, jnp.asarray(state_cmd, jnp.float32)))
    sim.close()
    rng = np.random.default_rng(seed + 1)
    tilt = quat_from_rotvec(jnp.asarray(rng.normal(0.0, noise.att, (n, 3)), jnp.float32))
    quat = np.asarray(quat_multiply(jnp.asarray(quat, jnp.float32), tilt), np.float64)
    return make_log(
        time=np.arange(n) / log_freq, pos=pos + rng.normal(0.0, noise.pos, pos.shape),
        quat=quat / np.linalg.norm(quat, axis=-1, keepdims=True), vel=vel + rng.normal(0.0, noise.vel, vel.shape),
        cmd=cmd, ang_vel=ang_vel + rng.normal(0.0, noise.gyro, ang_vel.shape),
    )  # fmt: skip


def _hover_start(sim) -> object:  # noqa: ANN001
    """The sim's data with the drone hovering at (0, 0, 1) m, rotors (or thrust state) at hover."""
    data = sim.data
    p, s = data.params, data.states
    weight = p.mass * -p.gravity[..., 2:3]
    if sim.dynamics == Dynamics.first_principles:
        rotor = jnp.broadcast_to(rpm_for_thrust(p.thrust_coef, weight / 4), s.rotor_vel.shape)
    elif p.thrust_lag_coef is not None:
        rotor = jnp.broadcast_to((weight - p.thrust_offset) / p.thrust_gain, s.rotor_vel.shape)
    else:
        rotor = s.rotor_vel
    state_cmd = data.controls.state.staged_cmd.at[..., 2].set(1.0)
    states = s.replace(pos=s.pos.at[..., :].set(jnp.array([0.0, 0.0, 1.0])), rotor_vel=rotor)
    return data.replace(
        states=states, controls=data.controls.replace(state=data.controls.state.replace(staged_cmd=state_cmd))
    )


def recovery_errors(truth: DroneFile, fitted: dict, rpm_range: tuple[float, float] | None = None) -> dict[str, float]:
    """Largest error per fitted key: relative for the scaled fields, in hover thrusts for the additive ones.

    Entries that are zero in the truth are skipped (the fit keeps them zero). With `rpm_range`
    (first_principles) also `thrust_curve` and `torque_curve`: the largest relative error of the
    fitted polynomial over that range of rotor speeds [RPM]. Over the narrow range a flight
    spans, W and W^2 are nearly collinear, so the curve is pinned down far better than its
    coefficients.
    """
    base = params_from_table(truth.table, 1, 1)
    hover = float(base.mass[0, 0, 0]) * float(-base.gravity[0, 0, 2])
    out = {}
    for field in FIT_FIELDS[truth.dynamics]:
        key = FIELD_SOURCES[field]
        true, got = np.asarray(truth.table[key], np.float64), np.asarray(fitted[key], np.float64)
        if field in ADDITIVE_FIELDS:
            out[key] = float(np.max(np.abs(got - true)) / hover)
        else:
            nonzero = true != 0
            out[key] = float(np.max(np.abs(got[nonzero] / true[nonzero] - 1.0)))
    if rpm_range is not None and truth.dynamics == Dynamics.first_principles:
        rpm = np.linspace(*rpm_range, 100)
        for key, name in (("thrust_coef", "thrust_curve"), ("torque_coef", "torque_curve")):
            curve_true, curve_got = (np.polyval(np.asarray(c)[::-1], rpm) for c in (truth.table[key], fitted[key]))
            out[name] = float(np.max(np.abs(curve_got / curve_true - 1.0)))
    return out


def main(argv: list[str] | None = None) -> None:
    """CLI: write a synthetic log and the drone file of its true parameters."""
    import argparse
    from pathlib import Path

    from sim.drone_file import shipped_drone, write_drone_file
    from sim.sysid.log import save_log

    parser = argparse.ArgumentParser(prog="python -m sim.sysid.synthetic", description=main.__doc__)
    parser.add_argument("out", type=Path, help="log file to write (.npz or .csv); the truth goes to <out>.truth.toml")
    parser.add_argument("--dynamics", required=True, choices=[d.value for d in Dynamics])
    parser.add_argument("--drone", default="cf2x_L250")
    parser.add_argument("--duration", type=float, default=30.0, help="[s]")
    parser.add_argument("--log-freq", type=int, default=100, help="[Hz]")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    truth = perturb(shipped_drone(args.drone, args.dynamics), seed=args.seed)
    save_log(args.out, fly(truth, duration=args.duration, log_freq=args.log_freq, seed=args.seed + 1))
    truth_path = args.out.with_suffix(".truth.toml")
    write_drone_file(truth_path, truth, f"True parameters of the synthetic log {args.out.name} (seed {args.seed}).")
    print(f"wrote {args.out} and {truth_path}")


if __name__ == "__main__":
    main()
